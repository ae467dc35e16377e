"""What runs around the control loop on a robot: the operator bus, the recorder and the
systemd notifications. One settings file (`--services FILE`, YAML):

    operator:   {enabled: true, usrpwd: {dictionary_file: /etc/pimd/credentials.txt}, ...}
    recording:  {enabled: false, directory: recordings, max_file_mb: 256, max_files: 20}

`DaemonServices.on_tick(loop)` is called after every tick; it never raises."""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

from pimd.input_files import read_text
from pimd.operator_bus import OperatorBus, OperatorLink
from pimd.operator_config import OperatorBusConfig
from pimd.recorder import Recorder, RecorderConfig, metadata_of
from pimd.safety import FAULT_WARN_EVERY_TICKS
from pimd.sdnotify import Notifier, Watchdog
from pimd.typed_config import from_dict, parse_yaml

log = logging.getLogger("pimd.services")
SAFE_MODES = ("passive", "hold", "damp")  # READY=1 once the robot talks and is in one of these


@dataclass(frozen=True)
class ServicesConfig:
    operator: OperatorBusConfig = field(default_factory=OperatorBusConfig)
    recording: RecorderConfig = field(default_factory=RecorderConfig)


def load_services_config(path: str | Path) -> ServicesConfig:
    path = Path(path)
    text = read_text(path, "services config")
    return from_dict(ServicesConfig, parse_yaml(text, str(path)) or {}, str(path))


class DaemonServices:
    def __init__(self, robot: str, cfg: ServicesConfig | None = None, notifier: Notifier | None = None):
        self.cfg = cfg if cfg is not None else ServicesConfig()
        self.name = self.cfg.operator.name or robot
        self.notifier = notifier if notifier is not None else Notifier()
        self.watchdog = Watchdog(self.notifier)
        self.bus: OperatorBus | None = None
        self.link: OperatorLink | None = None
        self.recorder: Recorder | None = None
        self.ready_sent = False
        self._overruns: int | None = None
        self._status = ""
        self._link_errors: dict[str, int] = {}  # error type -> times: one traceback each, not one per tick

    def start(self) -> "DaemonServices":
        """Opens the operator bus (if enabled). Raises PimdError before anything moves."""
        if self.cfg.operator.enabled:
            self.bus = OperatorBus(self.cfg.operator, self.name).open()
            self.link = OperatorLink(self.bus)
        return self

    def on_tick(self, loop) -> None:
        if self.recorder is None:  # the first tick: now the joint layout for the files is known
            try:
                self.recorder = Recorder(self.cfg.recording, self.name, metadata_of(loop))
            except Exception:  # a recorder that cannot start (no thread, no disk) never touches the robot
                log.exception("recorder not started; running without recording")
                self.recorder = Recorder(dataclasses.replace(self.cfg.recording, enabled=False), self.name,
                                         metadata_of(loop))
            if self.link is not None:
                self.link.recorder = self.recorder
        if self.link is not None:
            try:
                self.link.service(loop)
            except Exception as e:  # the operator may have lost control: stop walking
                name = type(e).__name__
                n = self._link_errors[name] = self._link_errors.get(name, 0) + 1
                if n == 1:
                    log.exception("operator link failed")
                elif n % FAULT_WARN_EVERY_TICKS == 0:
                    log.error("operator link failed again (%d times): %s: %s", n, name, e)
                loop.safety.trip("operator_link_error", 1, 0, loop.safety.reaction_of("heartbeat_lost"), loop.ticks)
        try:
            self.recorder.record_tick(loop)
        except Exception:  # a recording problem never touches the robot
            log.exception("recording failed; recording switched off")
            self.recorder.set_recording(False)
        self._notify_state(loop)
        overruns = loop.clock.overruns
        self.watchdog.tick(on_time=self._overruns is None or overruns == self._overruns)
        self._overruns = overruns

    def _notify_state(self, loop) -> None:
        mode = loop.modes.mode.value
        latched = loop.safety.latched
        text = f"mode {mode}" + (f"; {latched}" if latched is not None else "")
        if not self.ready_sent and loop.state is not None and mode in SAFE_MODES:
            self.ready_sent = True
            self.notifier.ready(text)
            self._status = text
        elif text != self._status:
            self._status = text
            self.notifier.status(text)

    def close(self) -> None:
        self.notifier.stopping()
        if self.bus is not None:
            self.bus.close()
        if self.recorder is not None:
            self.recorder.close()
        self.notifier.close()

    def __enter__(self) -> "DaemonServices":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
