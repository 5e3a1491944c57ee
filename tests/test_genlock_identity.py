"""Issue 30 item 3: the generator lock is keyed on the instrument's identity (*IDN? model and serial), so two
names for one generator (`localhost` and `127.0.0.1`) are one lock. The second process is refused with one clear
line after identifying the unit and sends nothing that changes it: the first sweep keeps its output on."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest
from bench_files import loopback_bench
from runner_helpers import GeneratorProcess, labrig_cmd, wait_until

from labrig.safety.genlock import GeneratorBusy, GeneratorLock, identity_key

PLAN = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


def test_two_resource_names_of_one_unit_share_the_lock(tmp_path, monkeypatch):
    monkeypatch.setenv("LABRIG_LOCK_DIR", str(tmp_path / "locks"))
    key = identity_key("33220A", "MY44012345")
    first = GeneratorLock("TCPIP0::localhost::5025::SOCKET", key)
    first.acquire()
    try:
        with pytest.raises(GeneratorBusy, match="in use by another labrig process"):
            GeneratorLock("TCPIP0::127.0.0.1::5025::SOCKET", identity_key("33220a", " my44012345 ")).acquire()
        other = GeneratorLock("TCPIP0::127.0.0.1::5025::SOCKET", identity_key("33220A", "MY00000001"))
        other.acquire()  # another unit is another lock
        other.release()
    finally:
        first.release()
    assert identity_key("33220A", "0") is None  # no serial: the resource string keys the lock


def sent_by(tmp_path) -> list[str]:
    return [line.split(">> ", 1)[1] for log in (tmp_path / "s2").glob("*/protocol.log")
            for line in log.read_text().splitlines() if ">> " in line]


@pytest.mark.slow
def test_a_second_name_for_a_driven_generator_is_refused_and_changes_nothing(tmp_path):
    generator = GeneratorProcess(tmp_path)
    watch = tmp_path / "watch"
    watch.mkdir()
    env = dict(os.environ, LABRIG_LOCK_DIR=str(tmp_path / "locks"))
    assert "127.0.0.1" in generator.resource
    first_bench = loopback_bench(tmp_path / "first.toml", generator.resource, watch, timeout_s=0.4)
    second_bench = loopback_bench(tmp_path / "second.toml", generator.resource.replace("127.0.0.1", "localhost"),
                                  watch, timeout_s=0.4)
    for bench in (first_bench, second_bench):  # the first step waits for its recording while the second runs
        bench.write_text(bench.read_text().replace("handoff_timeout_s = 20.0", "handoff_timeout_s = 300.0"))
    first = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", str(first_bench),
                                        "--sessions-dir", str(tmp_path / "s1"), "--yes", *PLAN),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                             start_new_session=True)
    try:
        wait_until(generator.output_on, 120, "the first sweep to switch on", first)
        second = subprocess.run(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", str(second_bench),
                                           "--sessions-dir", str(tmp_path / "s2"), "--yes", *PLAN),
                                capture_output=True, text=True, env=env, timeout=120)
        assert second.returncode == 2, second.stdout + second.stderr
        errors = [line for line in second.stderr.splitlines() if "error" in line]
        assert len(errors) == 1 and "in use by another labrig process" in errors[0], second.stderr
        assert "33220A serial" in second.stderr.replace("\n", " ")
        assert "-203" not in second.stdout + second.stderr and "Traceback" not in second.stderr
        assert second.stdout.rstrip().splitlines()[-1] == "generator output never switched on by this run"
        assert generator.output_on(), (first.poll(), sent_by(tmp_path))  # the first step is not switched off
        sent = sent_by(tmp_path)
        assert set(sent) <= {"*IDN?"}, sent  # identification only: no *CLS, *RST, not even OUTP OFF
        assert first.poll() is None
    finally:
        first.send_signal(signal.SIGINT)
        try:
            first.communicate(timeout=60)
        finally:
            if first.poll() is None:
                first.kill()
                first.communicate()
            generator.stop()
    assert not generator.output_on()
