"""A drive-on limit that holds when labrig's own process is frozen (SIGSTOP, a debugger, swap) or dies.

`DriveGuard` starts a small separate process (`python -m labrig.safety.drive_guard`) with its own VISA
connection to the generator and its own clock. Before each step's `OUTP ON` labrig arms it with the step's
limit (`arm`), after the confirmed `OUTP OFF` it disarms it. Its one rule: if the limit passes while armed, or
labrig's end of the pipe closes while armed (labrig died), it sends `OUTP OFF` on its own connection and reads
it back. It sends nothing else but `*IDN?` once at start: on the emulator a second client is read-only except
for `OUTP OFF` (docs/instruments.md); whether a real 33220A accepts a second LAN client is not documented, so
if the guard cannot connect, labrig says so once and keeps its in-process watchdog thread only.

It runs in its own session (no terminal signals reach it) and exits when labrig's end of the pipe closes, so
it can never outlive labrig by more than its final `OUTP OFF`.
"""

from __future__ import annotations

import logging
import os
import select
import subprocess
import sys
import time

log = logging.getLogger(__name__)
#: How long labrig waits for the guard to connect before going on without it.
START_TIMEOUT_S = 20.0
#: How long the guard keeps trying OUTP OFF on an unresponsive generator before it gives up.
SWITCH_OFF_BUDGET_S = 3.0


class DriveGuard:
    """labrig's end of the guard process; every method is a no-op once the guard is unavailable."""

    def __init__(self, resource: str, backend: str, timeout_s: float) -> None:
        self.resource = resource
        self.available = False
        self.problem: str | None = None
        self._tripped = False
        self._buffer = b""
        try:
            self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
                [sys.executable, "-m", "labrig.safety.drive_guard", resource, backend, str(timeout_s)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            self._proc = None
            self.problem = f"could not start the drive guard process ({exc.strerror})"
            return
        reply = self._read_line(START_TIMEOUT_S + timeout_s)
        if reply == "ready":
            self.available = True
            return
        self.problem = reply.removeprefix("unavailable ") if reply else "the drive guard did not start in time"
        self.close()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def arm(self, limit_s: float) -> None:
        """From now, the output is switched off by the guard if it is still on after `limit_s` seconds."""
        self._tripped = False
        self._send(f"arm {limit_s:.6f}")

    def disarm(self) -> None:
        self._send("disarm")

    def tripped(self) -> bool:
        """True if the guard switched the output off since the last `arm` (reads what it reported)."""
        while not self._tripped and self._proc is not None:
            line = self._read_line(0.0)
            if line is None:
                break
            self._tripped = line.startswith("tripped")
        return self._tripped

    def close(self, wait_s: float = 5.0) -> None:
        """Tell the guard to end (disarmed: it sends nothing; armed: it tries OUTP OFF first, for at most
        `SWITCH_OFF_BUDGET_S`) and reap it; `wait_s` 0 leaves it to finish on its own (labrig gave up on an
        unresponsive generator and must tell the operator now)."""
        proc, self._proc = self._proc, None
        self.available = False
        if proc is None:
            return
        try:
            if proc.stdin is not None:
                proc.stdin.write(b"quit\n")
                proc.stdin.close()
        except OSError:
            pass
        if wait_s <= 0:
            return
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
        if proc.stdout is not None:
            proc.stdout.close()

    def _send(self, line: str) -> None:
        if not self.available or self._proc is None or self._proc.stdin is None:
            return
        try:
            self._proc.stdin.write(line.encode() + b"\n")
            self._proc.stdin.flush()
        except OSError as exc:  # the guard died: labrig's own watchdog thread still holds the limit
            log.warning("the drive guard process is gone (%s): only the in-process watchdog remains", exc)
            self.available = False

    def _read_line(self, timeout_s: float) -> str | None:
        """One line from the guard within `timeout_s`, or None."""
        proc = self._proc
        if proc is None or proc.stdout is None:
            return None
        deadline = time.monotonic() + timeout_s
        fd = proc.stdout.fileno()
        while b"\n" not in self._buffer:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                return None
            chunk = os.read(fd, 4096)
            if not chunk:
                return None
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode(errors="replace").strip()


# ---- the guard process ----------------------------------------------------------------------------------------

def _say(line: str) -> None:
    try:
        os.write(1, (line + "\n").encode())
    except OSError:
        pass


def _switch_off(connection: object) -> bool:
    """OUTP OFF on the guard's own connection, read back; never raises."""
    from labrig.drivers.scpi import SCPIConnection

    assert isinstance(connection, SCPIConnection)
    deadline = time.monotonic() + SWITCH_OFF_BUDGET_S
    while time.monotonic() < deadline:
        try:
            connection.send_urgent("OUTP OFF")
            if not connection.query_bool("OUTP?"):
                return True
        except Exception:  # noqa: BLE001 - the guard's one job is to keep trying briefly
            time.sleep(0.2)
    return False


def guard_main(resource: str, backend: str, timeout_s: float) -> int:
    """The guard's loop: read `arm S` / `disarm` / `quit` lines; switch off on expiry or EOF while armed."""
    import signal

    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGPIPE):
        signal.signal(signum, signal.SIG_IGN)  # only labrig's pipe (or SIGKILL) ends the guard
    from labrig.drivers.scpi import SCPIConnection

    try:
        connection = SCPIConnection.open(resource, timeout_s, backend=backend)
    except Exception as exc:  # noqa: BLE001 - reported to labrig, which goes on without the guard
        _say(f"unavailable could not open a second connection to {resource} ({str(exc).splitlines()[0]})")
        return 1
    _say("ready")
    deadline: float | None = None
    pending = b""
    stdin = sys.stdin.fileno()
    while True:
        wait = None if deadline is None else max(0.0, deadline - time.monotonic())
        ready, _, _ = select.select([stdin], [], [], wait)
        if not ready:  # the limit passed while armed: labrig is frozen or stuck
            _say("tripped " + ("confirmed" if _switch_off(connection) else "not-confirmed"))
            deadline = None
            continue
        chunk = os.read(stdin, 4096)
        if not chunk:  # labrig is gone
            if deadline is not None:
                _switch_off(connection)
            break
        pending += chunk
        while b"\n" in pending:
            raw, pending = pending.split(b"\n", 1)
            words = raw.decode(errors="replace").split()
            if not words:
                continue
            if words[0] == "arm" and len(words) == 2:
                deadline = time.monotonic() + float(words[1])
            elif words[0] == "disarm":
                deadline = None
            elif words[0] == "quit":  # still armed: labrig could not confirm OFF itself, so try too
                if deadline is not None:
                    _switch_off(connection)
                connection.close()
                return 0
    connection.close()
    return 0


if __name__ == "__main__":
    sys.exit(guard_main(sys.argv[1], sys.argv[2], float(sys.argv[3])))
