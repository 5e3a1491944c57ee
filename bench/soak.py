"""Soak test of issues 9 and 30: N random faults against a short sim sweep, each followed by `labrig resume` until
complete.

Usage: python bench/soak.py [--trials 60] [--seed 1] [--keep DIR] [--minutes M]

Faults, drawn at random (seeded) for every trial: SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGUSR1, SIGALRM, a burst of 4
SIGINTs, SIGKILL, SIGSTOP (the process frozen for 2-4 s, then continued), an unresponsive generator, a vanished
generator (link refused), a foreign *RST of the generator, a full disk (a small tmpfs, when this machine can mount
one: root), and media damage (one video of the finished session deleted, bit-flipped, truncated or its header
overwritten, then the documented recovery: resume --yes, sessions check, check --repair, analyze). Each fault
lands at a random moment of a real `labrig run-sweep` process on the sim bench (realtime clock). The sweep runs
in a child that records the emulator's real output state on exit (and every 20 ms, for SIGKILL), so "output
left on" is the instrument's state, not what labrig believed.

Prints one line per trial as it ends, then per fault kind and in total: trials, failures (trials that missed any
goal), output left on after a catchable fault without the front-panel line (goal 0), output left on after SIGKILL
(a killed process cannot switch anything off: `labrig safe` is the remedy), steps lost or duplicated after
resume (goal 0), silent corruptions — a journaled step whose video does not verify, or a session called complete
that is not (goal 0) — and recoveries that failed (media damage: a step of the recovery path failing, or
`analyze` measuring fewer than every step; goal 0). FAIL is printed if a goal is missed.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from labrig.testing import fill_disk

CATCHABLE = ["sigint", "sigterm", "sighup", "sigquit", "sigusr1", "sigalrm", "sigint_burst", "unresponsive", "vanished",
             "foreign_reset"]
#: Faults that are not a signal to end the sweep: it must still be complete after resume, with nothing lost.
OTHER = ["sigstop", "media_damage"]
DAMAGE = ["delete", "flip", "truncate", "header"]
PLAN = ["--start", "30k", "--stop", "39k", "--step", "3k", "--repeats", "1", "--settle", "0.2s", "--record", "0.3s",
        "--realtime"]
SIGNALS = {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sighup": signal.SIGHUP, "sigquit": signal.SIGQUIT,
           "sigusr1": signal.SIGUSR1, "sigalrm": signal.SIGALRM, "sigkill": signal.SIGKILL}

CHILD = r"""
import sys, threading, time, atexit
from pathlib import Path
import labrig.rig as rig
state_file, fault, at_step, delay = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
original_world, original_on = rig.Rig._start_world, rig.Rig.output_on
count = {"on": 0}

def start_world(self):
    started = original_world(self)  # (world, resource); older labrig: the resource, with self.world set
    world = started[0] if isinstance(started, tuple) else self.world
    def report():
        while True:
            state_file.write_text("on" if world.emulator.snapshot().output_on else "off")
            time.sleep(0.02)
    threading.Thread(target=report, daemon=True).start()
    atexit.register(lambda: state_file.write_text("on" if world.emulator.snapshot().output_on else "off"))
    return started

def inject(world):
    time.sleep(delay)
    if fault == "unresponsive":
        world.server.faults.delay_s = 30.0
    elif fault == "vanished":
        world.server.faults.refuse = True
        world.server.drop_connections()
    elif fault == "foreign_reset":
        world.emulator.handle("*RST")

def output_on(self):
    original_on(self)
    count["on"] += 1
    if count["on"] == at_step and fault in ("unresponsive", "vanished", "foreign_reset"):
        threading.Thread(target=inject, args=(self.world,), daemon=True).start()

rig.Rig._start_world, rig.Rig.output_on = start_world, output_on
from labrig.cli.main import main
sys.argv = ["labrig", *sys.argv[5:]]
main()
"""


def labrig(*args: str) -> list[str]:
    return [sys.executable, "-c", "from labrig.cli.main import main; main()", *args]


def mount_tmpfs(folder: Path) -> bool:
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=240m", "tmpfs", str(folder)], capture_output=True)
    return done.returncode == 0


def journal_lines(sessions: Path) -> int:
    journals = list(sessions.glob("*/steps.jsonl"))
    return sum(1 for line in journals[0].read_text().splitlines() if line.strip()) if journals else 0


def run_trial(fault: str, rng: random.Random, sessions: Path, disk: Path | None) -> dict:
    """One faulted sweep, then resumes until complete; returns what was observed."""
    state_file = sessions.parent / f"emulator-{sessions.name}.txt"
    delay = rng.uniform(0.0, 0.6)
    child = [sys.executable, "-c", CHILD, str(state_file), fault, str(rng.randint(1, 4)), str(delay), "run-sweep",
             "--robot", "60deg", "--sessions-dir", str(sessions), *PLAN]
    proc = subprocess.Popen(child, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    ballast: list[Path] = []
    if fault in SIGNALS or fault in ("sigint_burst", "disk_full", "sigstop"):
        deadline = time.monotonic() + 120
        while journal_lines(sessions) < 1 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(delay * 2)
        if proc.poll() is None:
            if fault == "disk_full" and disk is not None:
                ballast = fill_disk(disk)
            elif fault == "sigint_burst":
                for _ in range(4):
                    proc.send_signal(signal.SIGINT)
                    time.sleep(rng.uniform(0.02, 0.3))
            elif fault == "sigstop":
                proc.send_signal(signal.SIGSTOP)
                time.sleep(rng.uniform(2.0, 4.0))
                proc.send_signal(signal.SIGCONT)
            elif fault in SIGNALS:
                proc.send_signal(SIGNALS[fault])
    try:
        out, err = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    for path in ballast:
        path.unlink()
    lines = (out + err).strip().splitlines()
    told_front_panel = any("front panel" in line for line in lines[-3:])
    left_on = state_file.exists() and state_file.read_text() == "on"
    folder = next(sessions.iterdir(), None)
    resumes = 0
    while folder is not None and resumes < 3 and _status(folder) != "complete":
        resumes += 1
        subprocess.run(labrig("resume", str(folder)), capture_output=True, text=True, timeout=300)
    recovery_failed, traceback = 0, "Traceback" in err
    code = proc.returncode
    if fault == "media_damage" and folder is not None:
        recovery_failed, traceback, code = _damage_and_recover(folder, rng)
    return {"fault": fault, "left_on": left_on, "told": told_front_panel, "traceback": traceback,
            "code": code, "recovery_failed": recovery_failed, **_check(folder)}


def _damage_and_recover(folder: Path, rng: random.Random) -> tuple[int, bool, int]:
    """Damage one video of the finished session, then the documented recovery path; (failed, traceback, 1)."""
    from labrig.session.store import Session

    records = Session(folder).steps()
    if not records:
        return 1, False, 0
    video = folder / rng.choice(records).video
    how = rng.choice(DAMAGE)
    data = bytearray(video.read_bytes())
    if how == "delete":
        video.unlink()
    else:
        if how == "flip":
            for at in range(len(data) // 2, len(data) // 2 + 64):
                data[at] ^= 0xFF
        elif how == "truncate":
            del data[len(data) // 2:]
        else:
            data[:16] = b"\0" * 16
        video.write_bytes(bytes(data))
    steps = [("resume", str(folder), "--yes"), ("sessions", "check", str(folder)),
             ("sessions", "check", str(folder), "--repair"), ("analyze", str(folder), "--name", "soak", "--jobs", "1"),
             ("sessions", "check", str(folder))]
    failed, traceback = 0, False
    for args in steps:
        done = subprocess.run(labrig(*args), capture_output=True, text=True, timeout=600)
        traceback = traceback or "Traceback" in done.stderr
        n = len(Session(folder).manifest.plan.steps())
        if done.returncode != 0 or (args[0] == "analyze" and f"{n} of {n} steps" not in " ".join(done.stdout.split())):
            failed = 1
    return failed, traceback, 1


def _status(folder: Path) -> str:
    try:
        return json.loads((folder / "session.json").read_text())["status"]
    except (OSError, ValueError, KeyError):
        return "unreadable"


def _check(folder: Path | None) -> dict:
    """Lost/duplicated steps and silent corruptions of a session after its resumes."""
    from labrig.integrity import check_record, frames_in_file
    from labrig.session.store import Session

    if folder is None:
        return {"lost": 0, "duplicated": 0, "corrupt": 0, "complete": False, "no_session": True}
    session = Session(folder)
    plan = session.manifest.plan
    planned = {s.step_id for s in plan.steps()}
    records = session.steps()
    journaled = [r.step_id for r in records]
    corrupt = 0
    for record in records:
        if check_record(folder, record) is not None or frames_in_file(folder / record.video) != record.frames:
            corrupt += 1
    complete = session.manifest.status == "complete"
    speeds = session.speeds() if (folder / "speeds.csv").exists() else None
    if complete and (speeds is None or sorted(speeds["step_id"]) != sorted(planned)):
        corrupt += 1
    return {"lost": len(planned - set(journaled)), "duplicated": len(journaled) - len(set(journaled)),
            "corrupt": corrupt, "complete": complete, "no_session": False}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--keep", type=Path, default=None, help="keep the sessions in this folder")
    parser.add_argument("--minutes", type=float, default=None,
                        help="start no new trial after this many minutes (the report covers the trials run)")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    root = args.keep or Path(tempfile.mkdtemp(prefix="labrig-soak-"))
    disk = root / "small-disk"
    has_disk = mount_tmpfs(disk)
    kinds = CATCHABLE + OTHER + ["sigkill"] + (["disk_full"] if has_disk else [])
    results = []
    started = time.monotonic()
    try:
        for trial in range(args.trials):
            if args.minutes is not None and time.monotonic() - started > 60 * args.minutes:
                print(f"time limit of {args.minutes:g} min reached: {trial} of {args.trials} trials run", flush=True)
                break
            fault = rng.choice(kinds)
            base = disk if fault == "disk_full" else root
            result = run_trial(fault, rng, base / f"t{trial:03d}", disk if fault == "disk_full" else None)
            results.append(result)
            print(f"trial {trial + 1:3d}/{args.trials} {fault:13s} exit {result['code']:4d}  "
                  f"{'FAILED' if _failed(result) else 'ok':6s} left on {'yes' if result['left_on'] else 'no ':3s} "
                  f"lost {result['lost']} dup {result['duplicated']} corrupt {result['corrupt']} "
                  f"complete {'yes' if result['complete'] else 'no'}  ({time.monotonic() - started:.0f} s)", flush=True)
            if fault == "disk_full":  # keep the tmpfs free for the next disk trial
                shutil.rmtree(base / f"t{trial:03d}", ignore_errors=True)
    finally:
        if has_disk:
            subprocess.run(["umount", "-l", str(disk)], check=False)
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    report(results, has_disk)


def _failed(r: dict) -> bool:
    """A trial that missed a goal (output left on unannounced after a catchable fault, a step lost, duplicated or
    silently corrupt, the session not completed, a failed recovery, a traceback)."""
    unannounced = r["left_on"] and not r["told"] and r["fault"] != "sigkill"
    return bool(unannounced or r["lost"] or r["duplicated"] or r["corrupt"] or not r["complete"]
                or r["recovery_failed"] or r["traceback"])


def report(results: list[dict], has_disk: bool) -> None:
    by_kind: dict[str, Counter] = defaultdict(Counter)
    for r in results:
        c = by_kind[r["fault"]]
        c["trials"] += 1
        c["failed"] += _failed(r)
        c["recovery_failed"] += r["recovery_failed"]
        c["left_on_unannounced"] += r["left_on"] and not r["told"] and r["fault"] != "sigkill"
        c["left_on_announced"] += r["left_on"] and r["told"]
        c["left_on_after_sigkill"] += r["left_on"] and r["fault"] == "sigkill"
        c["lost"] += r["lost"]
        c["duplicated"] += r["duplicated"]
        c["corrupt"] += r["corrupt"]
        c["not_complete"] += not r["complete"]
        c["traceback"] += r["traceback"]
        c["hit"] += r["code"] != 0
    total = sum(by_kind.values(), Counter())
    print(f"{'fault':14s} trials  failed  hit  on-unannounced  on-announced  on-after-kill  lost  dup  corrupt  "
          "incomplete  recovery-failed  traceback")
    for kind, c in sorted(by_kind.items()) + [("TOTAL", total)]:
        print(f"{kind:14s} {c['trials']:6d}  {c['failed']:6d}  {c['hit']:3d}  {c['left_on_unannounced']:14d}  "
              f"{c['left_on_announced']:12d}  {c['left_on_after_sigkill']:13d}  {c['lost']:4d}  {c['duplicated']:3d}  "
              f"{c['corrupt']:7d}  {c['not_complete']:10d}  {c['recovery_failed']:15d}  {c['traceback']:9d}")
    print("hit: the sweep ended early because of the fault (the others finished before it landed)")
    if not has_disk:
        print("note: disk-full faults skipped (no tmpfs could be mounted: needs root)")
    goals = {"output left on after a catchable fault without the front-panel line": total["left_on_unannounced"],
             "steps lost": total["lost"], "steps duplicated": total["duplicated"],
             "silent corruptions": total["corrupt"], "sessions not completed by resume": total["not_complete"],
             "failed recoveries of a damaged video": total["recovery_failed"], "tracebacks": total["traceback"]}
    for what, count in goals.items():
        print(f"{'FAIL' if count else 'ok  '} {what}: {count} (goal 0)")


if __name__ == "__main__":
    main()
