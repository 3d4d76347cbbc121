"""Where the walk's spoken cues go: the log and the report always, speech where it is installed, the phone.

Why a port with several sinks: the same cue ("Car 2.8 m ahead, go left") must
reach the VIP (text-to-speech on the companion computer, or the phone as
STATUSTEXT for its screen reader), the operator (the log) and the report
(with the time it was said, so latency can be measured), and in simulation a
WAV file per cue that a person can listen to afterwards.  Each sink is small;
:class:`CueFanout` sends one cue to all of them and a failing sink never stops
the walk (it is logged once and dropped).
"""

from __future__ import annotations

import logging
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from mission.cue_policy import CuePriority, SpokenCue

__all__ = ["CueFanout", "CueSink", "EspeakSink", "LogSink", "RecordingSink", "StatusTextSink", "espeak_available"]

log = logging.getLogger("mission.cues")

#: MAV_SEVERITY per cue priority: a phone's ground-station app reads CRITICAL and WARNING aloud first.
_SEVERITY = {CuePriority.CRITICAL: 2, CuePriority.WARNING: 4, CuePriority.TURN: 5, CuePriority.INFO: 6}


class CueSink(Protocol):
    """Anything that takes a cue: ``say`` must return quickly (speech runs in the background)."""

    def say(self, cue: SpokenCue) -> None: ...


class LogSink:
    """The operator's view: one log line (and a printed line) per cue."""

    def __init__(self, echo: bool = True) -> None:
        self.echo = echo

    def say(self, cue: SpokenCue) -> None:
        log.info("%7.1f s %-8s %s", cue.time_s, cue.priority.name, cue.text)
        if self.echo:
            print(f"  {cue.time_s:7.1f} s  [{cue.priority.name.lower()}] {cue.text}", flush=True)


@dataclass
class RecordingSink:
    """Every cue with its time, for the report (``walk.json``'s ``cues``)."""

    cues: list[SpokenCue] = field(default_factory=list)

    def say(self, cue: SpokenCue) -> None:
        self.cues.append(cue)

    def to_json(self) -> list[dict]:
        return [{"time_s": round(c.time_s, 2), "priority": c.priority.name.lower(), "text": c.text} for c in self.cues]


def espeak_available() -> str | None:
    """The espeak-ng (or espeak) executable, or None when no speech synthesiser is installed."""
    return shutil.which("espeak-ng") or shutil.which("espeak")


class EspeakSink:
    """Text-to-speech with espeak-ng (a Debian package): aloud, or into one WAV file per cue.

    ``wav_dir`` set: each cue becomes ``cue-NNN.wav`` there (simulation: a person can
    listen to the walk afterwards); unset: spoken on the default audio device.
    A more urgent cue interrupts one still being spoken (a warning must not wait
    behind a turn instruction).
    """

    def __init__(self, executable: str, *, wav_dir: Path | None = None, words_per_minute: int = 160) -> None:
        self.executable = executable
        self.wav_dir = wav_dir
        self.words_per_minute = words_per_minute
        self._speaking: tuple[subprocess.Popen, CuePriority] | None = None
        self.files: list[Path] = []
        if wav_dir is not None:
            wav_dir.mkdir(parents=True, exist_ok=True)

    def say(self, cue: SpokenCue) -> None:
        command = [self.executable, "-s", str(self.words_per_minute)]
        if self.wav_dir is not None:
            path = self.wav_dir / f"cue-{len(self.files):03d}.wav"
            self.files.append(path)
            subprocess.run([*command, "-w", str(path), cue.text], check=True, capture_output=True, timeout=30)
            return
        if self._speaking is not None:
            process, priority = self._speaking
            if process.poll() is None and cue.priority > priority:
                process.terminate()
        self._speaking = (subprocess.Popen([*command, cue.text], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                          cue.priority)


class StatusTextSink:
    """The cue as STATUSTEXT to the VIP's phone (the FOLLOW_TARGET sender), for its screen reader."""

    def __init__(self, send) -> None:
        """``send(severity, text)``: e.g. the follow endpoint's ``FollowMePeer.statustext``."""
        self._send = send

    def say(self, cue: SpokenCue) -> None:
        self._send(_SEVERITY[cue.priority], cue.text[:50])  # STATUSTEXT carries 50 characters per message


class CueFanout:
    """One cue to every sink; a sink that fails is logged once and dropped, the walk goes on."""

    def __init__(self, sinks: list[CueSink]) -> None:
        self.sinks = list(sinks)

    def say(self, cue: SpokenCue) -> None:
        for sink in list(self.sinks):
            try:
                sink.say(cue)
            except Exception as exc:  # speech or the phone failing must never stop the guidance
                log.warning("cue sink %s failed (%s): dropped", type(sink).__name__, exc)
                self.sinks.remove(sink)
