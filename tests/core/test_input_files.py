"""A named input file that is missing, a folder, unreadable or not UTF-8 is one line naming it and
what it was meant to be, from every reader and CLI that takes one."""
import os
from pathlib import Path

import pytest

from pimd import cli
from pimd.export import cli as export_cli
from pimd.errors import ConfigError
from pimd.input_files import read_text
from pimd.train import plot


@pytest.fixture
def unreadable(tmp_path) -> Path:
    """A file that exists and fails to read even as root: /proc/self/mem at offset 0 is unmapped (EIO)."""
    if not os.path.exists("/proc/self/mem"):
        pytest.skip("needs Linux /proc")
    p = tmp_path / "bad.yaml"
    p.symlink_to("/proc/self/mem")
    return p


def test_each_failure_names_the_file_and_what_it_is(tmp_path, unreadable):
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"a: \xff\xfe\n")
    cases = [(tmp_path / "none.yaml", "none.yaml: robot config not found"),
             (tmp_path, f"{tmp_path}: is a folder, not a robot config"),
             (unreadable, "bad.yaml: robot config not readable: Input/output error"),
             (binary, r"bin.yaml: robot config is not UTF-8 text (byte 3: b'\xff')")]
    for path, msg in cases:
        with pytest.raises(ConfigError) as e:
            read_text(path, "robot config")
        assert str(e.value).endswith(msg) and "\n" not in str(e.value)
    assert read_text(_text(tmp_path), "robot config") == "a: 1\n"


def _text(tmp_path: Path) -> Path:
    p = tmp_path / "ok.yaml"
    p.write_text("a: 1\n")
    return p


def test_clis_refuse_an_unreadable_or_binary_file_with_exit_2(tmp_path, unreadable, capsys):
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"\xff\xfe")
    runs = [(cli.main, ["--robot", str(unreadable), "--emulate", "--duration", "1"], "robot config not readable"),
            (cli.main, ["--robot", "gr1", "--emulate", "--duration", "1", "--services", str(unreadable)],
             "services config not readable"),
            (plot.main, [str(binary)], "log is not UTF-8 text")]
    for suffix in (".onnx", ".pt"):
        policy = unreadable.with_suffix(suffix)
        policy.symlink_to("/proc/self/mem")
        runs.append((cli.main, ["--robot", "gr1", "--emulate", "--duration", "1", "--policy", str(policy)],
                     f"bad{suffix}: policy file not readable: Input/output error"))
    runs.append((export_cli.main, [str(unreadable.with_suffix(".pt")), "-o", str(tmp_path / "out")],
                 "bad.pt: not readable: Input/output error"))
    for main, argv, msg in runs:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
