"""pimd-emulate and Ctrl-C, found by the CLI sweep: exit 130 (SIGTERM, a normal stop, stays 0)."""
import json
import signal
import subprocess
import sys


def _serve_then(sig, tmp_path) -> tuple[int, str]:
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen([sys.executable, "-P", "-m", "pimd.drivers.emulate_cli", "--robot", "gr1", "--lidar", "off",
                             "--duration", "60", "--summary", str(summary)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()  # the endpoints line: serving from here on
        assert "pimd-emulate: gr1 over fsa-udp" in line, line
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert "Traceback" not in err, err
    assert json.loads(summary.read_text())  # the summary is still written
    return proc.returncode, err


def test_ctrl_c_while_serving_exits_130(tmp_path):
    """It exited 0, as if the --duration had run out."""
    code, _ = _serve_then(signal.SIGINT, tmp_path)
    assert code == 130


def test_sigterm_while_serving_is_a_normal_stop(tmp_path):
    code, _ = _serve_then(signal.SIGTERM, tmp_path)
    assert code == 0
