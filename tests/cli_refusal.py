"""A CLI run that must be refused: exit 2 and one line on stderr, which is returned."""
import pytest


def refused(capsys, cli, argv) -> str:
    with pytest.raises(SystemExit) as e:
        raise SystemExit(cli(argv))
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert e.value.code == 2 and len(err) == 1, err
    return err[0]
