"""`pimd-emulate` as a separate process for the wire tests: started, waited for (its endpoints
file), and stopped with SIGTERM, which makes it write its summary and exit 0."""
from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

START_S = 60.0  # bound on the emulator coming up (MuJoCo model, servers)


@dataclass
class Served:
    endpoints: Path
    summary: Path
    exit_code: int | None = None  # set once stopped

    def served(self) -> dict:
        return json.loads(self.endpoints.read_text())

    def truth(self) -> dict:
        return json.loads(self.summary.read_text())


@contextlib.contextmanager
def pimd_emulate(robot: str, tmp_path: Path, *args: str, preexec_fn=None):
    """Yields a Served once the endpoints file exists; on leaving, stops the emulator (killed if
    it does not stop) and records its exit code. `preexec_fn`: run in the emulator's process before
    it starts (its scheduling)."""
    served = Served(tmp_path / "endpoints.json", tmp_path / "emulator.json")
    with (tmp_path / "emulator.err").open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "pimd.drivers.emulate_cli", "--robot", robot, *args, "--write-endpoints",
             str(served.endpoints), "--summary", str(served.summary), "--duration", "120"],
            stdout=subprocess.DEVNULL, stderr=log, preexec_fn=preexec_fn)
        try:
            deadline = time.monotonic() + START_S
            while not served.endpoints.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert served.endpoints.exists(), f"pimd-emulate wrote no endpoints file (exit {proc.poll()})"
            yield served
            proc.send_signal(signal.SIGTERM)
            served.exit_code = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
