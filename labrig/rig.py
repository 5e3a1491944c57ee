"""The open bench: generator, amplifier and camera wired together, with the safe state guaranteed on exit."""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

from labrig.bench_file import BenchConfig, SimConfig
from labrig.drivers.agilent33220a import Agilent33220A
from labrig.drivers.amplifier import KrohnHite7602M
from labrig.drivers.camera.base import Camera, Recording
from labrig.drivers.errors import ConnectionFailed, DriverError, LimitExceeded
from labrig.errors import ConfigError, LabrigError
from labrig.plan import SweepPlan
from labrig.safety.drive_guard import DriveGuard
from labrig.safety.genlock import GeneratorBusy, GeneratorLock, identity_key
from labrig.surroundings import Lab, Surroundings

if TYPE_CHECKING:
    from labrig.simworld.world import SimWorld

log = logging.getLogger(__name__)
#: Time a step's drive-on may take beyond settle + record (switching, read-backs, closing the video file).
DRIVE_ON_HEADROOM_S = 1.0
#: Pauses between attempts of `Rig.safe_off` (None ends the attempts): about 2 s in all.
SAFE_OFF_RETRY_PAUSES_S = (0.25, 0.5, 1.0, None)
#: Longest time `Rig.safe_off` keeps trying before it gives up and tells the operator to use the front panel.
SAFE_OFF_BUDGET_S = 6.0
#: Relative tolerance of the after-recording check of frequency and amplitude against the step's read-back.
STATE_TOLERANCE = 1e-6
ABANDONED = "labrig-safe-off-abandoned"
FRONT_PANEL = "could not confirm OFF: switch the generator's output off at its front panel now"


@dataclass(frozen=True)
class Readback:
    """What the generator reports after a step was configured."""

    freq_hz: float
    vpp: float
    load_ohm: float


class ForeignChange(LabrigError):
    """The generator's state changed during a step without labrig asking (another program, a reset, the panel)."""


@dataclass(frozen=True)
class PlanCheck:
    """The outcome of checking a whole plan against every limit of the bench."""

    generator_vpp: float
    vpp_ceiling: float
    max_current_a: float
    drive_on_per_step_s: float


def make_amplifier(config: BenchConfig) -> KrohnHite7602M:
    amp = config.amplifier
    return KrohnHite7602M(gain_v_per_v=amp.gain_v_per_v, max_output_v_peak=amp.max_output_v_peak,
                          max_current_a_peak=amp.max_current_a_peak, input_impedance_ohm=amp.input_impedance_ohm,
                          slew_v_per_us=amp.slew_v_per_us)


def check_plan(config: BenchConfig, plan: SweepPlan) -> PlanCheck:
    """Check every step of `plan` against the safety limits, the amplifier and the generator; raise on the first."""
    safety = config.safety
    if plan.volts > safety.max_pzt_volts:
        raise ConfigError(f"plan voltage {plan.volts:g} V exceeds safety.max_pzt_volts = {safety.max_pzt_volts:g} V",
                          "lower --volts, or raise the limit in the bench file if the PZT and amplifier allow it")
    if plan.drive_on_per_step_s + DRIVE_ON_HEADROOM_S > safety.max_drive_on_s:
        raise ConfigError(f"each step keeps the output on for {plan.drive_on_per_step_s:g} s (settle + record) plus "
                          f"up to {DRIVE_ON_HEADROOM_S:g} s of switching and read-back, more than "
                          f"safety.max_drive_on_s = {safety.max_drive_on_s:g} s",
                          "shorten --settle/--record or raise the limit in the bench file")
    amplifier = make_amplifier(config)
    freqs = plan.possible_frequencies()  # an adaptive plan: every frequency it may still place, checked now
    try:
        for freq in freqs:
            amplifier.check_drive(float(freq), plan.volts, config.pzt.capacitance_f)
    except LimitExceeded as exc:
        if plan.adaptive is None:
            raise
        raise LimitExceeded(f"the adaptive plan may place steps anywhere in {plan.start_hz:g}-{plan.stop_hz:g} Hz, "
                            f"and {exc.problem}", f"{exc.fix}; or narrow --start/--stop") from None
    vpp = amplifier.generator_vpp_for(plan.volts)
    ceiling = amplifier.generator_vpp_for(safety.max_pzt_volts)
    for freq in (float(freqs.min()), float(freqs.max())):
        Agilent33220A.validate_sine(freq, vpp, load_ohm=config.amplifier.generator_load_ohm, max_vpp=ceiling)
    current = 2 * np.pi * float(freqs.max()) * config.pzt.capacitance_f * plan.volts
    return PlanCheck(generator_vpp=vpp, vpp_ceiling=ceiling, max_current_a=current,
                     drive_on_per_step_s=plan.drive_on_per_step_s)


class Rig:
    """Opens a bench's instruments (starting the simulated world for the `sim` bench) and keeps them safe.

    Usage: `with Rig(config, robot=...) as bench:` — on leaving the block by any path the generator's
    output is switched off (confirmed by read-back where the link allows) and the instruments are released.
    """

    def __init__(self, config: BenchConfig, *, sim_robot=None, realtime: bool = False,
                 open_camera: bool = True, operator_message=None, visa_library: str | None = None) -> None:
        self.config = config
        #: An explicit VISA library path (the --visa-library option) overrides the file's backend name.
        self.visa_backend = visa_library or config.generator.visa_backend
        self.amplifier = make_amplifier(config)
        self.vpp_ceiling = self.amplifier.generator_vpp_for(config.safety.max_pzt_volts)
        self._sim_robot = sim_robot
        self._realtime = realtime
        self._open_camera = open_camera
        self.world: SimWorld | None = None
        self.surroundings: Surroundings = Lab()
        self._safe_lock = threading.RLock()
        self._off_confirmed = False
        self._ever_connected = False
        self._gave_up = False  # safe_off spent its budget: later calls do not keep the operator waiting again
        self._lock: GeneratorLock | None = None
        self.guard: DriveGuard | None = None
        self.operator_message = operator_message or _print_to_operator
        self.generator: Agilent33220A | None = None
        #: The generator last opened, kept after close() so its link statistics can still be read.
        self.last_generator: Agilent33220A | None = None
        self.camera: Camera | None = None

    # ---- lifecycle ------------------------------------------------------------------------
    def open(self) -> Rig:
        try:
            resource = self.config.generator.resource
            if self.config.is_simulated:
                world, resource = self._start_world()  # a private emulator: nothing to share, nothing to lock
                self.world = self.surroundings = world
            self.generator = Agilent33220A.open(resource, timeout_s=self.config.generator.timeout_s,
                                                max_vpp=self.vpp_ceiling, backend=self.visa_backend)
            if not self.config.is_simulated:
                self._lock_identified(resource)  # after *IDN? (which changes nothing), before any setting
            self._ever_connected = True
            self.last_generator = self.generator
            self.generator.prepare_safe(self.config.amplifier.generator_load_ohm)
            if not self.config.is_simulated:  # the sim's emulator lives (and freezes) in this process
                self._start_guard(resource)
            if self._open_camera:
                self.camera = self._make_camera()
                self.camera.open()
        except BaseException:
            self.close()
            raise
        return self

    def _lock_identified(self, resource: str) -> None:
        """Take the generator's lock, keyed on its identity. If another process holds it, the link is closed
        sending nothing more: the output belongs to that process (not even OUTP OFF, which would stop its
        step), and this one switched nothing on."""
        assert self.generator is not None
        ident = self.generator.identity
        self._lock = GeneratorLock(resource, identity_key(ident.model, ident.serial),
                                   f"{ident.manufacturer} {ident.model} serial {ident.serial} (at {resource})")
        try:
            self._lock.acquire()
        except GeneratorBusy:
            self._lock = None
            generator, self.generator = self.generator, None
            _quietly(generator.close, "closing the generator")
            raise

    def _start_guard(self, resource: str) -> None:
        from labrig.safety.drive_guard import DriveGuard

        guard = DriveGuard(resource, self.visa_backend, self.config.generator.timeout_s)
        if guard.available:
            self.guard = guard
        else:
            log.warning("no drive guard process (%s): safety.max_drive_on_s holds only while labrig runs",
                        guard.problem)

    def arm_guard(self, limit_s: float) -> None:
        """Before OUTP ON: the guard process switches the output off after `limit_s` even if labrig freezes."""
        if self.guard is not None:
            self.guard.arm(limit_s)

    def disarm_guard(self) -> None:
        """After the step: disarmed only once OFF was read back (else the guard keeps its deadline)."""
        if self.guard is not None and self._off_confirmed:
            self.guard.disarm()

    def guard_tripped(self) -> bool:
        return self.guard is not None and self.guard.tripped()

    def _start_world(self) -> tuple[SimWorld, str]:
        """Start the sim world; returns it and its emulator's VISA resource."""
        from labrig.simworld.world import SimWorld

        if self._sim_robot is None:
            from labrig.robot import load_robot
            from labrig.simworld.robot import SimRobot

            profile = load_robot("60deg")
            self._sim_robot = SimRobot(profile.params, profile.drive_amplitude_per_volt,
                                       self.config.sim or SimConfig(), profile.name)
        world = SimWorld(self.config, self._sim_robot, realtime=self._realtime)
        return world, world.start()

    def _make_camera(self) -> Camera:
        from labrig.cameras import CameraContext, make_camera

        return make_camera(self.config.camera, CameraContext(self.world, self.operator_message))

    def close(self) -> None:
        """Output off first, then release everything; never raises."""
        self.safe_off()
        guard, self.guard = self.guard, None
        if guard is not None:
            if self._off_confirmed:
                guard.disarm()
            wait_s = 0.0 if self._gave_up else 5.0  # still armed (OFF not confirmed): it tries too, on its own
            _quietly(lambda: guard.close(wait_s), "ending the drive guard")  # if labrig gave up already
        if self.generator is not None and not self._gave_up:  # a hung link would only hang here too
            _quietly(self.generator.local, "returning the generator to local control")
            _quietly(self.generator.close, "closing the generator")
        self.generator = None
        if self.camera is not None:
            _quietly(self.camera.close, "closing the camera")
            self.camera = None
        if self.world is not None:
            self.world.stop()  # kept, stopped, so callers can still inspect the simulated instruments
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> Rig:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # ---- identity -------------------------------------------------------------------------
    def identities(self) -> dict[str, str]:
        out = {"amplifier": self.amplifier.describe()}
        if self.generator is not None:
            ident = self.generator.identity
            out["generator"] = f"{ident.manufacturer} {ident.model} serial {ident.serial} firmware {ident.firmware}"
        if self.camera is not None:
            out["camera"] = self.camera.describe()
        return out

    # ---- per-step actions -----------------------------------------------------------------
    def configure(self, freq_hz: float, pzt_volts: float) -> Readback:
        """Set frequency and amplitude for `pzt_volts` at the PZT, with the output off; read both back."""
        if pzt_volts > self.config.safety.max_pzt_volts:
            raise LimitExceeded(f"{pzt_volts:g} V at the PZT exceeds safety.max_pzt_volts = "
                                f"{self.config.safety.max_pzt_volts:g} V — lower the voltage")
        self.amplifier.check_drive(freq_hz, pzt_volts, self.config.pzt.capacitance_f)
        vpp = self.amplifier.generator_vpp_for(pzt_volts)
        gen = self._gen()
        load = self._ensure_prepared(gen)
        readback = gen.configure_sine(freq_hz, vpp)
        return Readback(freq_hz=readback.frequency_hz, vpp=readback.amplitude_vpp, load_ohm=load)

    def _ensure_prepared(self, gen: Agilent33220A) -> float:
        """Before any amplitude is programmed: the load setting must still be the prepared one. After a reset
        (power glitch, another program) it is 50 Ω, so a Vpp meant for high-Z would double: prepare again.
        Returns the load setting read back (Ω; math.inf for high-Z)."""
        expected = self.config.amplifier.generator_load_ohm
        load = gen.output_load()
        if math.isinf(load) if math.isinf(expected) else math.isclose(load, expected, rel_tol=1e-3):
            return load
        log.warning("the generator's load setting is %s Ω, not the prepared %s Ω (was it reset?): preparing it "
                    "again before programming the amplitude", load, expected)
        gen.prepare_safe(expected)
        return gen.output_load()

    def link_opens(self) -> int:
        """How often the generator link was opened so far (compare before and after a step)."""
        return self._gen().connection.opens

    def check_state(self, readback: Readback, link_opens: int) -> None:
        """After a recording, with the output still on: the link must not have been lost meanwhile and the
        generator must still be as this step set it (output on, same frequency, amplitude and load). Anything
        else voids the step."""
        gen = self._gen()
        if gen.connection.opens != link_opens:
            raise ConnectionFailed(f"the link to {gen.connection.name} was lost during the step and re-opened; "
                                   "the generator may have been reset meanwhile, so the step is not kept",
                                   "check the cable or network, then labrig resume SESSION redoes the step")
        on, freq, vpp, load = gen.output_state()
        if gen.connection.opens != link_opens:
            raise ConnectionFailed(f"the link to {gen.connection.name} was lost during the step and re-opened; "
                                   "the step is not kept",
                                   "check the cable or network, then labrig resume SESSION redoes the step")
        same_load = math.isinf(load) if math.isinf(readback.load_ohm) else math.isclose(load, readback.load_ohm)
        if on and same_load and math.isclose(freq, readback.freq_hz, rel_tol=STATE_TOLERANCE) and \
                math.isclose(vpp, readback.vpp, rel_tol=STATE_TOLERANCE):
            return
        raise ForeignChange(
            f"the generator changed during the recording (output {'on' if on else 'OFF'}, {freq:g} Hz, {vpp:g} Vpp, "
            f"load {load:g} Ω instead of on, {readback.freq_hz:g} Hz, {readback.vpp:g} Vpp, load "
            f"{readback.load_ohm:g} Ω); the step is not kept",
            "make sure no other program, person or power glitch touches the generator, then labrig resume SESSION")

    def output_on(self) -> None:
        self._off_confirmed = False
        self._gen().output_on()

    def output_off(self) -> bool:
        """Switch the output off; True once read back OFF (the driver raises if it reads ON or cannot tell)."""
        self._gen().output_off()
        self._off_confirmed = True
        return True

    def safe_off(self) -> bool:
        """OUTP OFF on any connection state, retried (a cable glitch heals) for at most `SAFE_OFF_BUDGET_S`;
        returns whether OFF was read back. Never raises; once the budget was spent it does not try again."""
        if self.generator is None:
            return self._off_confirmed
        if self._off_confirmed:
            return True
        if self._gave_up:
            return False
        with self._safe_lock:
            if self._off_confirmed or self._gave_up:
                return self._off_confirmed
            attempt = threading.Thread(target=self._safe_off_attempts, args=(self.generator,), daemon=True,
                                       name="labrig-safe-off")
            attempt.start()
            attempt.join(SAFE_OFF_BUDGET_S)
            if self._off_confirmed:
                return True
            self._gave_up = True
            attempt.name = ABANDONED  # its late complaints would land after the operator's final line
        log.error(FRONT_PANEL)
        return False

    def _safe_off_attempts(self, generator: Agilent33220A) -> None:
        deadline = time.monotonic() + SAFE_OFF_BUDGET_S
        for pause in SAFE_OFF_RETRY_PAUSES_S:
            try:
                if generator.safe_off():
                    self._off_confirmed = True
                    return
            except Exception as exc:  # noqa: BLE001 - safe_off is the last line of defence
                log.error("safe_off failed: %s", exc)
            if pause is None or time.monotonic() + pause > deadline:
                return
            time.sleep(pause)

    @property
    def safe_state(self) -> str:
        """What is known of the output: `off_confirmed`, `off_not_confirmed`, or `never_switched_on` (no link
        was ever opened, so nothing could have been switched on by this process)."""
        if self._off_confirmed:
            return "off_confirmed"
        return "off_not_confirmed" if self._ever_connected else "never_switched_on"

    def wait(self, seconds: float) -> None:
        """Let `seconds` pass on the bench's clock (the sim bench's own, or the wall clock)."""
        if seconds > 0:
            self.surroundings.wait(seconds)

    # ---- recording (camera.start_on: "time" or "sync") ---------------------------------------
    def arm_recording(self, record_s: float, dest_stem: Path, settle_s: float) -> None:
        """Before the drive goes on: arm the camera; for `sync`, also set the generator to start on a trigger."""
        start = self.config.camera.start_on
        if start == "sync":
            from labrig.sync_drive import prepare_sync

            prepare_sync(self._gen())
        self._camera().arm(record_s, dest_stem, start=start, delay_s=settle_s if start == "sync" else 0.0)

    def settle_and_record(self, settle_s: float, on_phase: Callable[[str], None] = lambda phase: None,
                          on_captured: Callable[[], None] | None = None) -> Recording:
        """With the output on: let the drive settle, then record (sync: trigger first; the camera starts itself).
        `on_captured` runs once the last frame is in, while the camera may still be writing its files."""
        camera = self._camera()
        if self.config.camera.start_on == "sync":
            from labrig.sync_drive import fire_trigger

            fire_trigger(self._gen())
            camera.trigger(self.surroundings.trigger_time_s())
        on_phase("settle")
        self.wait(settle_s)
        on_phase("record")
        if self.config.camera.start_on == "time":
            camera.trigger()
        return camera.finish(on_captured)

    def _camera(self) -> Camera:
        if self.camera is None:
            raise RuntimeError("bench camera is not open")
        return self.camera

    def _gen(self) -> Agilent33220A:
        if self.generator is None:
            raise RuntimeError("bench is not open")
        return self.generator


def emergency_off(config: BenchConfig, visa_library: str | None = None) -> bool:
    """`OUTP OFF` on the wire before anything else — no identity check, no reset — then read it back.

    For `labrig safe`: it must work on a unit whose link is half broken or that answers `*IDN?` wrongly.
    """
    from labrig.drivers.scpi import SCPIConnection, VisaOpener

    gen = config.generator
    opener = VisaOpener(gen.resource, gen.timeout_s, visa_library or gen.visa_backend)
    connection = SCPIConnection(opener, gen.resource, timeout_s=gen.timeout_s)
    try:
        connection.send_urgent("OUTP OFF")
        return not connection.query_bool("OUTP?")
    except DriverError as exc:
        log.error("%s", exc)
        return False
    finally:
        connection.close()


class _AbandonedAttempts(logging.Filter):
    """Drops log records of a safe-off attempt that was given up on (it may still be blocked on a dead link)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.threadName != ABANDONED


if logging.lastResort is not None:
    logging.lastResort.addFilter(_AbandonedAttempts())


def _quietly(action, what: str) -> None:
    """Run a release step that must not stop the others (the output is already off)."""
    try:
        action()
    except Exception as exc:  # noqa: BLE001
        log.warning("%s failed: %s", what, exc)


def _print_to_operator(message: str) -> None:
    print(message, file=sys.stderr, flush=True)

