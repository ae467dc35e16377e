"""Flag values found wrong by the CLI sweep: one line naming the flag and the value, exit 2."""
import pytest

from pimd.cli import main
from cli_refusal import refused


@pytest.mark.parametrize("flag", ["--record", "--policy", "--services", "--sequence", "--terrain", "--endpoints"])
def test_an_empty_flag_value_is_refused_not_the_default(flag, capsys):
    """`--record "$DIR"` with DIR unset ran without recording; `--policy ""` ran the bundled stand policy."""
    for value in ("", " "):
        err = refused(capsys, main, ["--robot", "h1", "--emulate", "--duration", "0.1", flag, value])
        assert f"pimd: argument {flag}: empty value {value!r}" in err, err


def test_empty_values_for_the_other_commands(capsys):
    from pimd.drivers.emulate_cli import main as emulate
    from pimd.eval_cli import main as evaluate
    from pimd.export.cli import main as export
    from pimd.train.cli import main as train

    for cli, argv, says in ((emulate, ["--robot", "h1", "--write-endpoints", ""], "pimd-emulate: argument --write-endpoints"),
                            (emulate, ["--robot", "h1", "--summary", ""], "pimd-emulate: argument --summary"),
                            (export, ["", "--robot", "h1"], "pimd-export: argument checkpoint"),
                            (export, ["--stand", "--robot", "h1", "-o", ""], "pimd-export: argument -o/--out"),
                            (train, ["--robot", "h1", "--out", ""], "pimd-train: argument --out"),
                            (evaluate, ["--robot", "h1", "--policy", ""], "pimd-eval: argument --policy"),
                            (evaluate, ["--robot", "h1", "--terrain", ""], "pimd-eval: argument --terrain")):
        with pytest.raises(SystemExit) as e:
            cli(argv)
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and err.startswith(says) and "empty value ''" in err and "\n" not in err, err
