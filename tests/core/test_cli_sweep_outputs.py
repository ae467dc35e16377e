"""Output paths that cannot be written, found by the CLI sweep: refused before the run, one line.
os.access says yes to root for /proc (pimd on a robot often runs as root), so the check writes."""
import pytest

from pimd.cli import main as pimd
from pimd.drivers.emulate_cli import main as emulate
from cli_refusal import refused


def test_a_recording_folder_nobody_can_write_is_refused_before_the_run(capsys):
    """The run went on, the recorder logged 'recording stopped' and pimd exited 0 with nothing recorded."""
    err = refused(capsys, pimd, ["--robot", "h1", "--emulate", "--duration", "0.1", "--record", "/proc/pimd-rec"])
    assert err.startswith("pimd: --record /proc/pimd-rec: /proc is not writable"), err


def test_a_summary_file_nobody_can_write_is_refused_before_serving(capsys):
    """It was written at exit: a traceback after the whole run."""
    err = refused(capsys, emulate, ["--robot", "h1", "--duration", "1", "--summary", "/proc/pimd-summary.json"])
    assert err.startswith("pimd-emulate: --summary /proc/pimd-summary.json: folder /proc is not writable"), err


def test_the_check_leaves_nothing_behind(tmp_path):
    from pimd.output_paths import output_file, output_folder

    output_file(tmp_path / "a.json", "--x")
    output_folder(tmp_path / "new" / "deeper", "--y")
    assert list(tmp_path.iterdir()) == []
