"""Soak test of issue 9: N random faults against a short sim sweep, each followed by `labrig resume` until complete.

Usage: python bench/soak.py [--trials 50] [--seed 1] [--keep DIR]

Faults: SIGINT, SIGTERM, SIGHUP, SIGQUIT, a burst of 4 SIGINTs, SIGKILL, an unresponsive generator, a vanished
generator (link refused), a foreign *RST of the generator, and a full disk (a small tmpfs, when this machine can
mount one: root). Each fault lands at a random moment of a real `labrig run-sweep` process on the sim bench
(realtime clock). The sweep runs in a child that records the emulator's real output state on exit (and every
20 ms, for SIGKILL), so "output left on" is the instrument's state, not what labrig believed.

Prints per fault kind and in total: trials, output left on after a catchable fault without the front-panel line
(goal 0), output left on after SIGKILL (a killed process cannot switch anything off: `labrig safe` is the remedy),
steps lost or duplicated after resume (goal 0), silent corruptions — a journaled step whose video does not verify,
or a session called complete that is not (goal 0). FAIL is printed if a goal is missed.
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

CATCHABLE = ["sigint", "sigterm", "sighup", "sigquit", "sigint_burst", "unresponsive", "vanished", "foreign_reset"]
PLAN = ["--start", "30k", "--stop", "39k", "--step", "3k", "--repeats", "1", "--settle", "0.2s", "--record", "0.3s",
        "--realtime"]
SIGNALS = {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sighup": signal.SIGHUP, "sigquit": signal.SIGQUIT,
           "sigkill": signal.SIGKILL}

CHILD = r"""
import sys, threading, time, atexit
from pathlib import Path
import labrig.rig as rig
state_file, fault, at_step, delay = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
original_world, original_on = rig.Rig._start_world, rig.Rig.output_on
count = {"on": 0}

def start_world(self):
    resource = original_world(self)
    world = self.world
    def report():
        while True:
            state_file.write_text("on" if world.emulator.snapshot().output_on else "off")
            time.sleep(0.02)
    threading.Thread(target=report, daemon=True).start()
    atexit.register(lambda: state_file.write_text("on" if world.emulator.snapshot().output_on else "off"))
    return resource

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
    if fault in SIGNALS or fault in ("sigint_burst", "disk_full"):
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
    return {"fault": fault, "left_on": left_on, "told": told_front_panel, "traceback": "Traceback" in err,
            "code": proc.returncode, **_check(folder)}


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
    args = parser.parse_args()
    rng = random.Random(args.seed)
    root = args.keep or Path(tempfile.mkdtemp(prefix="labrig-soak-"))
    disk = root / "small-disk"
    has_disk = mount_tmpfs(disk)
    kinds = CATCHABLE + ["sigkill"] + (["disk_full"] if has_disk else [])
    results = []
    try:
        from rich.progress import track

        for trial in track(range(args.trials), description="soak"):
            fault = kinds[trial % len(kinds)] if trial < len(kinds) else rng.choice(kinds)
            base = disk if fault == "disk_full" else root
            results.append(run_trial(fault, rng, base / f"t{trial:03d}", disk if fault == "disk_full" else None))
            if fault == "disk_full":  # keep the tmpfs free for the next disk trial
                shutil.rmtree(base / f"t{trial:03d}", ignore_errors=True)
    finally:
        if has_disk:
            subprocess.run(["umount", "-l", str(disk)], check=False)
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    report(results, has_disk)


def report(results: list[dict], has_disk: bool) -> None:
    by_kind: dict[str, Counter] = defaultdict(Counter)
    for r in results:
        c = by_kind[r["fault"]]
        c["trials"] += 1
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
    print(f"{'fault':14s} trials  hit  on-unannounced  on-announced  on-after-kill  lost  dup  corrupt  incomplete  "
          "traceback")
    for kind, c in sorted(by_kind.items()) + [("TOTAL", total)]:
        print(f"{kind:14s} {c['trials']:6d}  {c['hit']:3d}  {c['left_on_unannounced']:14d}  "
              f"{c['left_on_announced']:12d}  {c['left_on_after_sigkill']:13d}  {c['lost']:4d}  {c['duplicated']:3d}  {c['corrupt']:7d}  "
              f"{c['not_complete']:10d}  {c['traceback']:9d}")
    print("hit: the sweep ended early because of the fault (the others finished before it landed)")
    if not has_disk:
        print("note: disk-full faults skipped (no tmpfs could be mounted: needs root)")
    goals = {"output left on after a catchable fault without the front-panel line": total["left_on_unannounced"],
             "steps lost": total["lost"], "steps duplicated": total["duplicated"],
             "silent corruptions": total["corrupt"], "sessions not completed by resume": total["not_complete"],
             "tracebacks": total["traceback"]}
    for what, count in goals.items():
        print(f"{'FAIL' if count else 'ok  '} {what}: {count} (goal 0)")


if __name__ == "__main__":
    main()
