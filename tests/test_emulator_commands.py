"""Command coverage: every command of the 33220A's command summary, with a valid and an invalid value.

Each row: (setup, valid command, invalid command, the error the invalid one queues). The valid command
must leave the error queue empty; the invalid one must queue exactly that error. A second test checks
that the rows reach every handler of the emulator's tree, so a new command cannot go untested.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.e33220a.common import COMMON
from labrig.drivers.sim.e33220a.parsing import split_header
from labrig.drivers.sim.e33220a.spec import Node, check_tree, resolve
from labrig.drivers.sim.e33220a.tree import ROOT

SUMMARY = [
    # APPLy
    ("", "APPL:SIN 1 KHZ,1 VRMS,0", "APPL:SIN 1 KHZ,1 PARSEC,0", -131),
    ("", "APPL:SQU 5e3,2,0.5", "APPL:SQU 5e3,2,0.5,9", -108),
    ("", "APPL:RAMP 10e3,1,0", "APPL:RAMP 1e6,1,0", -222),
    ("", "APPL:PULS 1e3,1,0", "APPL:PULS 1e3,20,0", -222),
    ("", "APPL:NOIS DEF,1,0", "APPL:NOIS DEF,1,", -109),
    ("", "APPL:DC DEF,DEF,4.5", "APPL:DC DEF,DEF,12", -222),
    ("", "APPL:USER 1e3,1,0", "APPL:USER 10e6,1,0", -222),
    ("", "APPL?", "APPL? 1", -108),
    # SOURce: function, frequency, levels
    ("", "FUNC SQU", "FUNC TRI", -224), ("", "FUNC?", "FUNC? 1", -108),
    ("", "FREQ 2 KHZ", "FREQ 30 MHZ", -222), ("", "FREQ? MAX", "FREQ? BIG", -224),
    ("", "VOLT 1 VRMS", "VOLT 1 PARSEC", -131), ("", "VOLT? MIN", "VOLT? 5", -224),
    ("", "VOLT:UNIT DBM", "VOLT:UNIT DBUV", -224), ("", "VOLT:UNIT?", "VOLT:UNIT? 1", -108),
    ("", "VOLT:OFFS 10 MV", "VOLT:OFFS 6", -222), ("", "VOLT:OFFS? MAX", "VOLT:OFFS? X", -224),
    ("", "VOLT:HIGH 1", "VOLT:HIGH 7", -222), ("", "VOLT:HIGH?", "VOLT:HIGH? X", -224),
    ("", "VOLT:LOW -1", "VOLT:LOW -7", -222), ("", "VOLT:LOW?", "VOLT:LOW? X", -224),
    ("", "VOLT:RANG:AUTO ONCE", "VOLT:RANG:AUTO MAYBE", -224), ("", "VOLT:RANG:AUTO?", "VOLT:RANG:AUTO? 1", -108),
    ("", "FUNC:SQU:DCYC 30", "FUNC:SQU:DCYC 90", -222), ("", "FUNC:SQU:DCYC? MIN", "FUNC:SQU:DCYC? X", -224),
    ("", "FUNC:RAMP:SYMM 50", "FUNC:RAMP:SYMM 150", -222), ("", "FUNC:RAMP:SYMM?", "FUNC:RAMP:SYMM? X", -224),
    ("", "PULS:PER 1 MS", "PULS:PER 3 KS", -222), ("", "PULS:PER? MIN", "PULS:PER? X", -224),
    ("", "FUNC:PULS:WIDT 200 US", "FUNC:PULS:WIDT 1", -222), ("", "FUNC:PULS:WIDT?", "FUNC:PULS:WIDT? X", -224),
    ("", "FUNC:PULS:DCYC 25", "FUNC:PULS:DCYC 100", -222), ("", "FUNC:PULS:DCYC?", "FUNC:PULS:DCYC? X", -224),
    ("", "FUNC:PULS:TRAN 10 NS", "FUNC:PULS:TRAN 1 US", -222), ("", "FUNC:PULS:TRAN?", "FUNC:PULS:TRAN? X", -224),
    ("", "FUNC:PULS:HOLD DCYC", "FUNC:PULS:HOLD EDGE", -224), ("", "FUNC:PULS:HOLD?", "FUNC:PULS:HOLD? 1", -108),
    ("", "FUNC:USER SINC", "FUNC:USER NOSUCH", 785), ("", "FUNC:USER?", "FUNC:USER? 1", -108),
    # OUTPut
    ("", "OUTP ON", "OUTP 2", -224), ("", "OUTP?", "OUTP? 1", -108),
    ("", "OUTP:LOAD INF", "OUTP:LOAD 20000", -222), ("", "OUTP:LOAD? MAX", "OUTP:LOAD? X", -224),
    ("", "OUTP:POL INV", "OUTP:POL UP", -224), ("", "OUTP:POL?", "OUTP:POL? 1", -108),
    ("", "OUTP:SYNC OFF", "OUTP:SYNC 5", -224), ("", "OUTP:SYNC?", "OUTP:SYNC? 1", -108),
    ("", "OUTP:TRIG ON", "OUTP:TRIG 5", -224), ("", "OUTP:TRIG?", "OUTP:TRIG? 1", -108),
    ("", "OUTP:TRIG:SLOP NEG", "OUTP:TRIG:SLOP UP", -224), ("", "OUTP:TRIG:SLOP?", "OUTP:TRIG:SLOP? 1", -108),
    # AM, FM, PM, FSK, PWM
    ("", "AM:DEPT 80", "AM:DEPT 150", -222), ("", "AM:DEPT? MAX", "AM:DEPT? X", -224),
    ("", "AM:INT:FUNC TRI", "AM:INT:FUNC SAW", -224), ("", "AM:INT:FUNC?", "AM:INT:FUNC? 1", -108),
    ("", "AM:INT:FREQ 1 KHZ", "AM:INT:FREQ 1 MHZ", -222), ("", "AM:INT:FREQ?", "AM:INT:FREQ? X", -224),
    ("", "AM:SOUR EXT", "AM:SOUR BUS", -224), ("", "AM:SOUR?", "AM:SOUR? 1", -108),
    ("", "AM:STAT ON", "AM:STAT 7", -224), ("", "AM:STAT?", "AM:STAT? 1", -108),
    ("", "FM:DEV 500", "FM:DEV 5 KHZ", -222), ("", "FM:DEV?", "FM:DEV? X", -224),
    ("", "FM:INT:FUNC SQU", "FM:INT:FUNC SAW", -224), ("", "FM:INT:FUNC?", "FM:INT:FUNC? 1", -108),
    ("", "FM:INT:FREQ 5", "FM:INT:FREQ 1 MHZ", -222), ("", "FM:INT:FREQ?", "FM:INT:FREQ? X", -224),
    ("", "FM:SOUR EXT", "FM:SOUR BUS", -224), ("", "FM:SOUR?", "FM:SOUR? 1", -108),
    ("", "FM:STAT ON", "FM:STAT 7", -224), ("", "FM:STAT?", "FM:STAT? 1", -108),
    ("", "PM:DEV 90", "PM:DEV 400", -222), ("", "PM:DEV?", "PM:DEV? X", -224),
    ("", "PM:INT:FUNC RAMP", "PM:INT:FUNC SAW", -224), ("", "PM:INT:FUNC?", "PM:INT:FUNC? 1", -108),
    ("", "PM:INT:FREQ 5", "PM:INT:FREQ 1 MHZ", -222), ("", "PM:INT:FREQ?", "PM:INT:FREQ? X", -224),
    ("", "PM:SOUR EXT", "PM:SOUR BUS", -224), ("", "PM:SOUR?", "PM:SOUR? 1", -108),
    ("", "PM:STAT ON", "PM:STAT 7", -224), ("", "PM:STAT?", "PM:STAT? 1", -108),
    ("", "FSK:FREQ 2 KHZ", "FSK:FREQ 30 MHZ", -222), ("", "FSK:FREQ?", "FSK:FREQ? X", -224),
    ("", "FSK:INT:RATE 50", "FSK:INT:RATE 1 MHZ", -222), ("", "FSK:INT:RATE?", "FSK:INT:RATE? X", -224),
    ("", "FSK:INT:FUNC SQU", "FSK:INT:FUNC SAW", -224), ("", "FSK:INT:FUNC?", "FSK:INT:FUNC? 1", -108),
    ("", "FSK:SOUR EXT", "FSK:SOUR BUS", -224), ("", "FSK:SOUR?", "FSK:SOUR? 1", -108),
    ("", "FSK:STAT ON", "FSK:STAT 7", -224), ("", "FSK:STAT?", "FSK:STAT? 1", -108),
    ("FUNC PULS", "PWM:DEV 5 US", "PWM:DEV 1", -222), ("", "PWM:DEV?", "PWM:DEV? X", -224),
    ("", "PWM:DEV:DCYC 5", "PWM:DEV:DCYC 80", -222), ("", "PWM:DEV:DCYC?", "PWM:DEV:DCYC? X", -224),
    ("", "PWM:INT:FUNC TRI", "PWM:INT:FUNC SAW", -224), ("", "PWM:INT:FUNC?", "PWM:INT:FUNC? 1", -108),
    ("", "PWM:INT:FREQ 5", "PWM:INT:FREQ 1 MHZ", -222), ("", "PWM:INT:FREQ?", "PWM:INT:FREQ? X", -224),
    ("", "PWM:SOUR EXT", "PWM:SOUR BUS", -224), ("", "PWM:SOUR?", "PWM:SOUR? 1", -108),
    ("FUNC PULS", "PWM:STAT ON", "PWM:STAT ON;:FUNC:SQU:DCYC X", -224), ("", "PWM:STAT?", "PWM:STAT? 1", -108),
    # Sweep and marker
    ("", "FREQ:STAR 200", "FREQ:STAR 30 MHZ", -222), ("", "FREQ:STAR?", "FREQ:STAR? X", -224),
    ("", "FREQ:STOP 20 KHZ", "FREQ:STOP 30 MHZ", -222), ("", "FREQ:STOP?", "FREQ:STOP? X", -224),
    ("", "FREQ:CENT 5 KHZ", "FREQ:CENT 30 MHZ", -222), ("", "FREQ:CENT?", "FREQ:CENT? X", -224),
    ("", "FREQ:SPAN 500", "FREQ:SPAN 50 MHZ", -222), ("", "FREQ:SPAN?", "FREQ:SPAN? X", -224),
    ("", "SWE:SPAC LOG", "SWE:SPAC SQRT", -224), ("", "SWE:SPAC?", "SWE:SPAC? 1", -108),
    ("", "SWE:TIME 2 S", "SWE:TIME 1000", -222), ("", "SWE:TIME?", "SWE:TIME? X", -224),
    ("", "SWE:STAT ON", "SWE:STAT 7", -224), ("", "SWE:STAT?", "SWE:STAT? 1", -108),
    ("", "MARK:FREQ 600", "MARK:FREQ 5 KHZ", -222), ("", "MARK:FREQ?", "MARK:FREQ? X", -224),
    ("", "MARK ON", "MARK 7", -224), ("", "MARK?", "MARK? 1", -108),
    # Burst
    ("", "BURS:MODE GAT", "BURS:MODE ONCE", -224), ("", "BURS:MODE?", "BURS:MODE? 1", -108),
    ("", "BURS:NCYC 5", "BURS:NCYC 0", -222), ("", "BURS:NCYC? MAX", "BURS:NCYC? X", -224),
    ("", "BURS:INT:PER 50 MS", "BURS:INT:PER 1000", -222), ("", "BURS:INT:PER?", "BURS:INT:PER? X", -224),
    ("", "BURS:PHAS 90", "BURS:PHAS 400", -222), ("", "BURS:PHAS?", "BURS:PHAS? X", -224),
    ("", "BURS:STAT ON", "BURS:STAT 7", -224), ("", "BURS:STAT?", "BURS:STAT? 1", -108),
    ("", "BURS:GATE:POL INV", "BURS:GATE:POL UP", -224), ("", "BURS:GATE:POL?", "BURS:GATE:POL? 1", -108),
    # Triggering
    ("", "TRIG:SOUR BUS", "TRIG:SOUR TIMER", -224), ("", "TRIG:SOUR?", "TRIG:SOUR? 1", -108),
    ("", "TRIG:SLOP NEG", "TRIG:SLOP UP", -224), ("", "TRIG:SLOP?", "TRIG:SLOP? 1", -108),
    ("", "TRIG:DEL 1 MS", "TRIG:DEL 100", -222), ("", "TRIG:DEL?", "TRIG:DEL? X", -224),
    ("TRIG:SOUR BUS", "TRIG", "TRIG 1", -108), ("TRIG:SOUR BUS", "TRIG:IMM", "TRIG:IMM 1", -108),
    ("TRIG:SOUR BUS", "*TRG", "*TRG 1", -108), ("", "*TRG;*CLS", "*TRG", -211),
    # State storage
    ("", "*SAV 1", "*SAV 7", -222), ("*SAV 2", "*RCL 2", "*RCL 3", 810),
    ("", "MEM:STAT:NAME 1,BENCH_A", "MEM:STAT:NAME 9,BENCH_A", -222),
    ("", "MEM:STAT:NAME? 1", "MEM:STAT:NAME? 9", -222),
    ("*SAV 3", "MEM:STAT:DEL 3", "MEM:STAT:DEL 4", 810),
    ("", "MEM:STAT:REC:AUTO ON", "MEM:STAT:REC:AUTO 7", -224), ("", "MEM:STAT:REC:AUTO?", "MEM:STAT:REC:AUTO? 1", -108),
    ("", "MEM:STAT:VAL? 1", "MEM:STAT:VAL? 1.5", -222), ("", "MEM:NST?", "MEM:NST? 1", -108),
    # Arbitrary waveforms
    ("", "DATA VOLATILE, 1, 0.5, 0, -0.5, -1", "DATA VOLATILE, 1, 2", -222),
    ("", "DATA:DAC VOLATILE, 8191, 0, -8191", "DATA:DAC VOLATILE, 9000", -222),
    ("DATA VOLATILE, 1, 0, -1", "DATA:COPY MYARB, VOLATILE", "DATA:COPY SINC", 782),
    ("DATA VOLATILE, 1, 0, -1;:DATA:COPY MYARB", "DATA:DEL MYARB", "DATA:DEL SINC", 786),
    ("FUNC:USER SINC;:FUNC USER", "DATA:DEL:ALL", "DATA:DEL:ALL 1", -108),
    ("", "DATA:CAT?", "DATA:CAT? 1", -108), ("", "DATA:NVOL:CAT?", "DATA:NVOL:CAT? 1", -108),
    ("", "DATA:NVOL:FREE?", "DATA:NVOL:FREE? 1", -108),
    ("", "DATA:ATTR:AVER? SINC", "DATA:ATTR:AVER? NOSUCH", 785),
    ("", "DATA:ATTR:CFAC? EXP_RISE", "DATA:ATTR:CFAC? NOSUCH", 785),
    ("", "DATA:ATTR:POIN? CARDIAC", "DATA:ATTR:POIN? VOLATILE", 785),
    ("", "DATA:ATTR:PTP? NEG_RAMP", "DATA:ATTR:PTP? NOSUCH", 785),
    ("", "FORM:BORD SWAP", "FORM:BORD BIG", -224), ("", "FORM:BORD?", "FORM:BORD? 1", -108),
    # System, display, unit, status
    ("", "SYST:ERR?", "SYST:ERR? 1", -108), ("", "SYST:ERR:NEXT?", "SYST:ERROR:NEXTT?", -113),
    ("", "SYST:VERS?", "SYST:VERS? 1", -108),
    ("", "SYST:BEEP", "SYST:BEEP 1", -108), ("", "SYST:BEEP:STAT OFF", "SYST:BEEP:STAT 3", -224),
    ("", "SYST:BEEP:STAT?", "SYST:BEEP:STAT? 1", -108),
    ("", "SYST:KLOC ON", "SYST:KLOC 3", -224), ("", "SYST:KLOC?", "SYST:KLOC? 1", -108),
    ("", "SYST:COMM:RLST REM", "SYST:COMM:RLST AWAY", -224), ("", "SYST:COMM:RLST?", "SYST:COMM:RLST? 1", -108),
    ("", "DISP OFF", "DISP 3", -224), ("", "DISP?", "DISP? 1", -108),
    ("", 'DISP:TEXT "HELLO"', "DISP:TEXT HELLO", -151), ("", "DISP:TEXT?", "DISP:TEXT? 1", -108),
    ("", "DISP:TEXT:CLE", "DISP:TEXT:CLE 1", -108),
    ("", "UNIT:ANGL RAD", "UNIT:ANGL GRAD", -224), ("", "UNIT:ANGL?", "UNIT:ANGL? 1", -108),
    ("", "STAT:QUES?", "STAT:QUES? 1", -108), ("", "STAT:QUES:EVEN?", "STAT:QUES:EVEN? 1", -108),
    ("", "STAT:QUES:COND?", "STAT:QUES:COND? 1", -108),
    ("", "STAT:QUES:ENAB 512", "STAT:QUES:ENAB 70000", -222), ("", "STAT:QUES:ENAB?", "STAT:QUES:ENAB? 1", -108),
    ("", "STAT:PRES", "STAT:PRES 1", -108),
    # IEEE 488.2 common commands
    ("", "*IDN?", "*IDN? 1", -108), ("", "*RST", "*RST 1", -108), ("", "*CLS", "*CLS 1", -108),
    ("", "*OPC", "*OPC 1", -108), ("", "*OPC?", "*OPC? 1", -108), ("", "*WAI", "*WAI 1", -108),
    ("", "*ESE 60", "*ESE 300", -222), ("", "*ESE?", "*ESE? 1", -108), ("", "*ESR?", "*ESR? 1", -108),
    ("", "*SRE 48", "*SRE 300", -222), ("", "*SRE?", "*SRE? 1", -108), ("", "*STB?", "*STB? 1", -108),
    ("", "*PSC 0", "*PSC 3", -224), ("", "*PSC?", "*PSC? 1", -108),
    ("", "*TST?", "*TST? 1", -108), ("", "*OPT?", "*OPT? 1", -108),
]


def fresh() -> Emulator33220A:
    return Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)


@pytest.mark.parametrize("setup, valid, invalid, code", SUMMARY, ids=[row[1] for row in SUMMARY])
def test_every_summary_command_with_a_valid_and_an_invalid_value(setup, valid, invalid, code):
    emu = fresh()
    if setup:
        emu.handle(setup)
        assert emu.error_queue() == [], f"setup {setup!r} queued errors"
    reply = emu.handle(valid)
    assert emu.error_queue() == [], f"{valid!r} queued {emu.error_queue()}"
    if valid.split()[0].endswith("?"):
        assert reply not in (None, ""), f"{valid!r} gave no reply"
    emu.handle(invalid)
    assert [entry[0] for entry in emu.error_queue()] == [code], f"{invalid!r} queued {emu.error_queue()}"
    emu.handle("*CLS")
    assert emu.handle("SYST:ERR?") == '+0,"No error"'


def _handlers(node: Node, path: str = "") -> set[tuple[str, str]]:
    found = set()
    for child in node.children:
        where = f"{path}:{child.keyword}"
        if child.set is not None:
            found.add((where, "set"))
        if child.get is not None:
            found.add((where, "get"))
        found |= _handlers(child, where)
    return found


def _reached(command: str) -> tuple[str, str]:
    header, _ = split_header(command)
    query = header.endswith("?")
    tokens = header.rstrip("?").lstrip(":").split(":")
    path = resolve(ROOT, tokens)
    assert path is not None, command
    return "".join(f":{node.keyword}" for node, _ in path), "get" if query else "set"


def test_the_summary_reaches_every_handler_of_the_tree():
    tree = _handlers(ROOT)
    reached = set()
    for _setup, valid, _, _ in SUMMARY:
        for part in valid.split(";"):
            if not part.lstrip(":").startswith("*"):
                reached.add(_reached(part.lstrip(":")))
    missing = sorted(tree - reached)
    assert not missing, f"commands never exercised: {missing}"
    common = {(name, kind) for name, handlers in COMMON.items() for kind in handlers}
    used = {(valid.split()[0].rstrip("?").upper(), "get" if "?" in valid.split()[0] else "set")
            for _, valid, _, _ in SUMMARY if valid.startswith("*")}
    assert common <= used | {("*TRG", "set")}, sorted(common - used)


def test_the_tree_is_well_formed():
    assert check_tree(ROOT) > 120
    with pytest.raises(ValueError, match="not callable"):
        check_tree(Node("", children=(Node("FREQ", set="_set_frequency"),)))  # type: ignore[arg-type]


_COMMANDS = sorted({part for row in SUMMARY for text in row[:3] if text for part in text.split(";")})


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(_COMMANDS), min_size=1, max_size=12))
def test_random_command_sequences_never_crash_and_keep_the_limits(commands):
    emu = fresh()
    for chunk in (commands[i:i + 3] for i in range(0, len(commands), 3)):
        reply = emu.handle(";".join(chunk))
        assert reply is None or isinstance(reply, str)
    assert len(emu.error_queue()) <= 20
    snap = emu.snapshot()
    assert 1e-6 <= snap.frequency_hz <= 20e6
    peak = abs(snap.offset_v) + (snap.amplitude_vpp / 2 if snap.function != "DC" else 0.0)
    vmax = 10.0 if snap.load_ohm == float("inf") else 10.0 * snap.load_ohm / (snap.load_ohm + 50)
    assert peak <= vmax * (1 + 1e-9)
    assert 0.0 <= emu.carrying(0.0, emu.clock() + 1.0) <= 1.0
