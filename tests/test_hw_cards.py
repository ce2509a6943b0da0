"""The card drivers (hw_bridge.cards) against the register-level emulator, and the port files."""

from __future__ import annotations

import errno
import os
import re
import tempfile

import numpy as np
import pytest

from hw_bridge import ports
from hw_bridge.cards import PCI1720, PCL833, CardError, TornReadError, check_isa_base
from hw_bridge.emulator import CardEmulator
from hw_bridge.ports import (
    DevPortIO,
    JournalEntry,
    PortOpenError,
    RecordingPortIO,
    SysfsResourceIO,
    journal_from_csv,
    journal_to_csv,
)
from prs3_env.robot import sensors
from prs3_env.sim.plant import Plant

PCI, PCL = 0xE000, 0x300


@pytest.fixture
def emu(robot) -> CardEmulator:
    return CardEmulator(Plant(robot), pci_base=PCI, pcl_base=PCL)


class WriteSpy:
    """Forwards to the emulator and records its DAC outputs after every write."""

    def __init__(self, emu: CardEmulator) -> None:
        self.emu = emu
        self.after_write: list[np.ndarray] = []

    def read8(self, port: int) -> int:
        return self.emu.read8(port)

    def write8(self, port: int, value: int) -> None:
        self.emu.write8(port, value)
        self.after_write.append(self.emu.output_volts)

    def close(self) -> None:
        pass


# --- PCI-1720 ----------------------------------------------------------------------------------

def test_dac_writes_update_each_channel_at_its_high_byte_without_a_strobe(robot, emu):
    spy = WriteSpy(emu)
    dac = PCI1720(spy, PCI, robot)
    dac.safe_start()
    np.testing.assert_array_equal(emu.output_volts, np.zeros(4))
    volts = np.array([1.234, -7.77, 9.9999])
    n_before = len(spy.after_write)
    codes = dac.write_volts(volts)
    np.testing.assert_array_equal(codes, sensors.volts_to_dac_code(robot, volts))
    expected = sensors.dac_output(robot, volts)
    steps = spy.after_write[n_before:]
    # immediate mode: a channel's output changes at its high-byte write, not at its low byte
    assert steps[0][0] == 0.0 and steps[1][0] == expected[0] and steps[1][1] == 0.0
    assert steps[3][1] == expected[1] and steps[5][2] == expected[2]
    np.testing.assert_array_equal(emu.output_volts[:3], expected)  # exact
    assert emu.output_volts[3] == 0.0
    emu.advance()
    np.testing.assert_array_equal(emu.applied_volts, expected)  # what the amplifiers receive
    # exactly 6 code bytes per command, no strobe; channel 3 untouched
    cmd = emu.journal[-6:]
    assert [e.offset for e in cmd] == [0, 1, 2, 3, 4, 5]
    assert all(e.card == "pci1720" for e in cmd)
    assert not any(e.offset == PCI1720.STROBE for e in emu.journal)
    dac.zero()
    np.testing.assert_array_equal(emu.output_volts, np.zeros(4))


def test_safe_start_from_power_on_limits_the_transient_to_one_write_per_channel(robot):
    # power-on as documented: every channel on 0-5 V at code 0, i.e. 0 V out
    emu = CardEmulator(Plant(robot))
    assert emu.unsafe_events == [] and emu.read8(0xE000 + 0x08) == 0x00
    report = PCI1720(emu, 0xE000, robot).safe_start()
    assert (report.range_before, report.range_after) == (0x00, 0xFF)
    assert [emu.channel_range(n) for n in range(4)] == [3, 3, 3, 3]
    np.testing.assert_array_equal(emu.output_volts, np.zeros(4))
    assert emu.journal[0][1:] == ("pci1720", 0x0F, 0x00)   # immediate mode first
    # code 0x800 on 0-5 V is +2.5 V until the very next write selects +-10 V: one register
    # write per channel and no simulated time; never negative, never more
    assert [e.channel for e in emu.unsafe_events] == [0, 1, 2, 3]
    assert all(e.volts == 2.5 and e.writes == 1 and e.held_s == 0.0
               for e in emu.unsafe_events)
    # a hot reset that kept +-10 V (JP5) and some output goes straight to 0 V at the first
    # high-byte write of each channel, with nothing worse on the way
    hot = CardEmulator(Plant(robot), power_on_range=0xFF,
                       power_on_codes=(0x900, 0x700, 0x800, 0x800))
    held = {e.channel: e.volts for e in hot.unsafe_events}
    assert set(held) == {0, 1}
    PCI1720(hot, 0xE000, robot).safe_start()
    np.testing.assert_array_equal(hot.output_volts, np.zeros(4))
    assert {e.channel: e.volts for e in hot.unsafe_events} == held   # no new transient
    # naive order: the range first, while the codes are 0: -10 V on every channel
    naive = CardEmulator(Plant(robot))
    naive.write8(0xE000 + 0x08, 0xFF)
    assert {e.channel for e in naive.unsafe_events} == {0, 1, 2, 3}
    assert all(e.volts == -10.0 for e in naive.unsafe_events)
    PCI1720(naive, 0xE000, robot).zero()
    np.testing.assert_array_equal(naive.output_volts, np.zeros(4))
    assert all(e.writes is not None and e.writes >= 2 for e in naive.unsafe_events)


def test_safe_start_refuses_a_card_whose_range_does_not_read_back(robot):
    class NoCard:
        def read8(self, port):
            return 0x00  # a register that never takes what is written

        def write8(self, port, value):
            pass

        def close(self):
            pass

    with pytest.raises(CardError, match="range register reads 0x00"):
        PCI1720(NoCard(), 0, robot).safe_start()


def test_write_codes_checks_its_input(robot, emu):
    dac = PCI1720(emu, PCI, robot)
    with pytest.raises(RuntimeError, match="safe_start"):
        dac.write_codes([2048, 2048, 2048])
    dac.safe_start()
    with pytest.raises(ValueError, match=r"codes\[1\] = 4096"):
        dac.write_codes(np.array([0, 4096, 1]))
    with pytest.raises(ValueError, match="shape"):
        dac.write_codes([1, 2])
    with pytest.raises(ValueError, match="voltage"):
        dac.write_volts([0.0, float("nan"), 0.0])


# --- PCL-833 -----------------------------------------------------------------------------------

def test_configure_writes_the_documented_registers(robot, emu):
    PCL833(emu, PCL, robot).configure()
    assert emu.pcl_registers == {0: 3, 1: 3, 2: 3, 3: 0, 4: 0, 5: 0, 6: 0x07, 8: 0}


def test_counts_track_the_plant_exactly_after_homing(robot, emu):
    enc = PCL833(emu, PCL, robot)
    enc.configure()
    emu.glitch_encoder(1, 12345)  # garbage before the reset
    q_home = emu.plant.q
    enc.home(q_home)
    np.testing.assert_array_equal(enc.read_counts(), [0, 0, 0])
    dac = PCI1720(emu, PCI, robot)
    dac.safe_start()
    g = emu.plant.gravity_voltage()
    for k in range(30):
        dac.write_volts(g + np.array([0.6, -0.4, 0.2]) * (1 if k < 15 else -1))
        emu.advance()
        counts = enc.read_counts()
        np.testing.assert_array_equal(
            counts, sensors.position_to_counts(robot, emu.plant.q, q_home))
    assert np.abs(counts).max() > 20  # the sliders did move
    np.testing.assert_allclose(enc.read_positions(), emu.plant.q,
                               atol=robot.encoder_resolution / 2 + 1e-12)


def test_24_bit_wrap_keeps_counts_continuous(robot):
    plant = Plant(robot)
    start = 2**24 - 100
    emu = CardEmulator(plant, initial_counts=start)
    enc = PCL833(emu, 0x300, robot)
    enc.configure()
    assert enc.read_raw().tolist() == [start] * 3
    enc.attach(start)
    z0 = robot.home_pose[0]
    raws, counts = [], []
    for k in range(1, 41):  # up 40 x 10 um = 0.4 mm: about 160 counts per slider
        plant.reset((z0 + 1e-5 * k, 0.0, 0.0))
        raws.append(enc.read_raw())
        counts.append(enc.read_counts())
    raws, counts = np.array(raws), np.array(counts)
    assert raws.min() < 100 and raws.max() > 2**24 - 100  # the registers did wrap
    truth = sensors.position_to_counts(robot, plant.q, emu.q_home) + start
    np.testing.assert_array_equal(counts[-1], truth)
    assert counts[-1].min() > 2**24  # continuous, past the register width
    steps = np.diff(counts, axis=0)
    assert steps.min() >= 0 and steps.max() < 10


def test_counters_are_read_top_low_middle_and_twice(robot, emu):
    class ReadSpy(WriteSpy):
        def __init__(self, emu):
            super().__init__(emu)
            self.reads: list[int] = []

        def read8(self, port):
            self.reads.append(port - PCL)
            return self.emu.read8(port)

    spy = ReadSpy(emu)
    enc = PCL833(spy, PCL, robot)
    enc.configure()
    enc.read_raw()
    assert spy.reads == [2, 0, 1, 6, 4, 5, 10, 8, 9] * 2


@pytest.mark.parametrize("latch", ["none", "top"])
def test_a_count_changing_between_byte_reads_is_caught_with_or_without_a_latch(robot, latch):
    # the slider moves 1 count during every byte read, across the 0x00FFFF -> 0x010000 carry
    emu = CardEmulator(Plant(robot), latch=latch, drift_per_read=(1, 0, 0))
    enc = PCL833(emu, 0x300, robot)
    enc.configure()
    enc.reset_counters()
    emu.glitch_encoder(0, 0x00FFFF - int(emu.counts()[0]))
    raw = int(enc.read_raw()[0])
    truth = int(emu.counts()[0])
    assert truth - 24 <= raw <= truth  # within the reads' own motion of the true count
    if latch == "none":
        emu.glitch_encoder(0, 0x00FFFF - int(emu.counts()[0]))
        top, low, mid = emu.read8(0x302), emu.read8(0x300), emu.read8(0x301)
        assert abs((top << 16 | mid << 8 | low) - 0x010000) > 0x8000  # one read alone tears
    wild = CardEmulator(Plant(robot), latch=latch, drift_per_read=(5000, 0, 0))
    enc = PCL833(wild, 0x300, robot)
    enc.configure()
    with pytest.raises(TornReadError, match="counter 0 gave 4 disagreeing values"):
        enc.read_raw()


@pytest.mark.parametrize("latch", ["none", "top"])
@pytest.mark.parametrize("drift", [(0, 0, 0), (3, 0, 7)])
def test_a_batch_of_reads_is_the_same_reads_one_by_one(robot, latch, drift):
    """CardEmulator.read_many (what the driver uses when its port offers it) gives the bytes,
    and leaves the counts, that as many read8 calls give and leave, drifting or not."""
    ports = [PCL + 4 * c + off for c in range(3) for off in (2, 0, 1)] * 2 + [PCL + 3, 0x2A0]
    one, batch = (CardEmulator(Plant(robot), latch=latch, drift_per_read=drift)
                  for _ in range(2))
    for emulator in (one, batch):
        emulator.glitch_encoder(0, 0x00FFFF - int(emulator.counts()[0]))  # across a carry
        emulator.glitch_encoder(2, 123_456)
    singles = [one.read8(p) for p in ports]
    assert batch.read_many(ports) == singles
    assert batch.counts().tolist() == one.counts().tolist()
    assert batch.registers().tolist() == one.registers().tolist()
    if drift == (0, 0, 0):  # the registers the batch found once are those of every read
        assert singles[:9] == singles[9:18]


def test_an_absent_card_reads_0xff_everywhere_and_writes_vanish(robot, emu):
    absent = PCL833(emu, 0x2A0, robot)
    assert absent.probe() == [0xFF] * 16
    absent.configure()
    absent.reset_counters()           # written to nothing: journaled as unmapped
    assert absent.read_raw().tolist() == [0xFFFFFF] * 3
    assert {e.card for e in emu.journal} == {"unmapped"}
    present = PCL833(emu, PCL, robot)
    assert present.probe() != [0xFF] * 16
    present.configure()
    present.reset_counters()
    assert present.read_raw().tolist() == [0, 0, 0]


def test_counters_count_only_in_the_quadrature_mode_they_are_given(robot, emu):
    enc = PCL833(emu, PCL, robot)
    q0 = emu.plant.q
    z0 = robot.home_pose[0]
    emu.plant.reset((z0 + 1e-3, 0.0, 0.0))      # 1 mm up: 400 counts at x4
    assert emu.registers().tolist() == [0, 0, 0]  # power-on mode 0: not counting
    emu.write8(PCL + 1, 1)                        # channel 1 in x1
    emu.write8(PCL + 2, 2)                        # channel 2 in x2
    enc.io.write8(PCL + 0, PCL833.MODE_X4)
    emu.plant.reset((z0 + 2e-3, 0.0, 0.0))      # 1 mm more
    moved = sensors.position_to_counts(robot, emu.plant.q, q0) - \
        sensors.position_to_counts(robot, np.array(q0) + 1e-3, q0)
    c = emu.counts()
    assert abs(c[0] - moved[0]) <= 1 and abs(c[1] - moved[1] / 4) <= 1
    assert abs(c[2] - moved[2] / 2) <= 1 and c[0] > 350


def test_pcl_base_must_be_an_aligned_isa_block():
    assert check_isa_base(0x300) == 0x300
    with pytest.raises(ValueError, match="not a multiple of 0x10"):
        check_isa_base(0x2A8)
    with pytest.raises(ValueError, match="outside the ISA I/O range"):
        check_isa_base(0xE000)
    with pytest.raises(ValueError, match="outside the ISA I/O range"):
        check_isa_base(0x80)


def test_encoder_faults(robot, emu):
    enc = PCL833(emu, PCL, robot)
    enc.configure()
    enc.home(emu.plant.q)
    emu.glitch_encoder(2, -500)
    np.testing.assert_array_equal(enc.read_counts(), [0, 0, -500])
    emu.freeze_encoder(0)
    emu.plant.reset((robot.home_pose[0] + 1e-3, 0.0, 0.0))
    c = enc.read_counts()
    assert c[0] == 0 and c[1] == sensors.position_to_counts(robot, emu.plant.q, emu.q_home)[1]
    assert c[1] > 300


def test_the_registers_follow_every_counter_event_with_the_robot_still(robot, emu):
    """The emulator computes its registers once per state (a dozen byte reads per sample):
    every event that changes a count without the robot moving shows at the next read."""
    enc = PCL833(emu, PCL, robot)
    enc.configure()
    enc.home(emu.plant.q)
    assert emu.registers().tolist() == [0, 0, 0]
    emu.glitch_encoder(1, 7)
    assert emu.registers().tolist() == [0, 7, 0]
    emu.freeze_encoder(2)
    emu.glitch_encoder(2, 5)                        # a frozen count jumps too
    assert emu.registers().tolist() == [0, 7, 5]
    emu.write8(PCL + 7, 0b010)                      # channel 1's reset held
    assert emu.registers().tolist() == [0, 0, 5]
    emu.write8(PCL + 7, 0)
    emu.write8(PCL + 0, 0)                          # channel 0 stops counting, keeps its count
    emu.glitch_encoder(0, -3)
    assert emu.registers().tolist() == [(1 << 24) - 3, 0, 5]
    np.testing.assert_array_equal(enc.read_counts(), [-3, 0, 5])


# --- driving the emulated robot ----------------------------------------------------------------

def test_gravity_voltage_through_the_drivers_holds_the_robot(robot, emu):
    dac, enc = PCI1720(emu, PCI, robot), PCL833(emu, PCL, robot)
    dac.safe_start()
    enc.configure()
    q0 = emu.plant.q
    enc.home(q0)
    g = emu.plant.gravity_voltage()
    for _ in range(100):
        dac.write_volts(g)
        emu.advance()
        q_read = enc.read_positions()
    assert emu.clock() == pytest.approx(1.0)
    assert np.abs(emu.plant.q - q0).max() < 1e-4
    assert np.abs(q_read - q0).max() < 1e-4
    dac.zero()
    # nothing but the start-up's one-write transients (test_safe_start_...)
    assert all(e.writes == 1 and e.held_s == 0.0 for e in emu.unsafe_events)
    # without the gravity voltage the robot does sink (the test can fail)
    emu.advance(0.5)
    assert (emu.plant.q - q0).max() < -1e-4


# --- ports and journals ------------------------------------------------------------------------

def test_devportio_round_trips_bytes_on_a_regular_file():
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "port")
        with open(path, "wb") as f:
            f.write(bytes(0x400))
        io = DevPortIO(path)
        io.write8(0x300, 0xAB)
        io.write8(0x302, 0x07)
        assert [io.read8(p) for p in (0x300, 0x301, 0x302)] == [0xAB, 0x00, 0x07]
        with open(path, "rb") as f:
            data = f.read()
        assert data[0x300] == 0xAB and data[0x302] == 0x07
        with pytest.raises(ValueError, match="port 0x10000"):
            io.write8(0x10000, 1)
        with pytest.raises(ValueError, match="value 256"):
            io.write8(0x300, 256)
        with pytest.raises(ValueError, match="port"):
            io.read8(-1)
        io.close()
        io.close()
        with SysfsResourceIO(path) as res:
            assert res.read8(0x300) == 0xAB


def test_opening_a_missing_port_file_names_it():
    with tempfile.TemporaryDirectory() as d:
        missing = os.path.join(d, "no-such-port")
        with pytest.raises(PortOpenError, match="no-such-port") as info:
            DevPortIO(missing)
        assert "does not exist" in str(info.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may open anything")
def test_permission_error_says_what_to_do():
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "locked")
        with open(path, "wb") as f:
            f.write(bytes(4))
        os.chmod(path, 0)
        with pytest.raises(PortOpenError, match="CAP_SYS_RAWIO"):
            DevPortIO(path)


@pytest.mark.parametrize("err, locked, words", [
    (errno.EACCES, False, "setcap cap_sys_rawio+ep"),
    (errno.EPERM, False, "CAP_SYS_RAWIO"),
    (errno.EPERM, True, "Secure Boot"),
])
def test_open_errors_say_what_to_do(monkeypatch, err, locked, words):
    def refuse(path, flags):
        raise PermissionError(err, os.strerror(err), path)

    monkeypatch.setattr(ports.os, "open", refuse)
    monkeypatch.setattr(ports, "kernel_locked_down", lambda: locked)
    with pytest.raises(PortOpenError, match=re.escape(words)) as info:
        DevPortIO("/dev/port")
    assert "/dev/port" in str(info.value) and info.value.errno == err


def test_journal_csv_round_trip(robot, emu):
    rec = RecordingPortIO(emu, clock=emu.clock, cards={"pci1720": (PCI, 0x20),
                                                       "pcl833": (PCL, 0x10)})
    dac, enc = PCI1720(rec, PCI, robot), PCL833(rec, PCL, robot)
    dac.safe_start()
    enc.configure()
    emu.advance()
    dac.write_volts([1.0, 2.0, 3.0])
    assert rec.journal == emu.journal  # the wrapper sees what the emulator decodes
    assert rec.journal[-1] == JournalEntry(0.01, "pci1720", 5,
                                           int(sensors.volts_to_dac_code(robot, 3.0)) >> 8)
    assert len(rec.journal) == 1 + 4 + 8 + 8 + 6
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "journal.csv")
        journal_to_csv(rec.journal, path)
        assert journal_from_csv(path) == rec.journal


def test_port_backend_on_files_standing_for_the_bar_and_dev_port(robot, tmp_path):
    """The real cards' backend, its two port files and a manual clock: what it writes lands at
    the registers' offsets, what it reads comes from the counters' bytes."""
    from hw_bridge.backends import PortBackend, SplitPortIO
    from hw_bridge.realtime import ManualClock

    bar, port = tmp_path / "resource2", tmp_path / "port"
    registers = bytearray(0x20)
    registers[0x08] = 0xFF  # a file reads back the range written
    bar.write_bytes(bytes(registers))
    port.write_bytes(bytes(0x400))
    clock = ManualClock(100.0)
    io = SplitPortIO(SysfsResourceIO(bar), DevPortIO(port), 0x300)
    backend = PortBackend(robot, io, 0, 0x300, clock)
    backend.start(np.full(3, robot.slider_min))
    # a file is no card: the configuration bytes written at +4..+6 are what "counter 1" reads;
    # homing took them as count 0, so move it 0x1234 counts on from there
    home = int(backend.encoders.last_raw[1])
    moved = home + 0x1234
    raw = bytearray(port.read_bytes())
    raw[0x304:0x307] = bytes([moved & 0xFF, moved >> 8 & 0xFF, moved >> 16 & 0xFF])
    port.write_bytes(bytes(raw))
    counts, q = backend.read()
    assert counts.tolist() == [0, 0x1234, 0]
    assert q[1] == pytest.approx(robot.slider_min + (0x1234 + 0.5) * robot.encoder_resolution)
    codes = backend.write(np.array([1.0, 0.0, -1.0]))
    dac = bar.read_bytes()
    assert [dac[0] | dac[1] << 8, dac[2] | dac[3] << 8, dac[4] | dac[5] << 8] == codes.tolist()
    assert backend.now() == 100.0 and backend.wait_until(100.01) == 0.0 and clock.now() == 100.01
    # the computation delay the bridge's predictions count on: measured from the start of the
    # encoder read to the end of the DAC write, within its bound
    assert backend.dac_delay() == 0.0  # the manual clock did not move between read and write
    backend.read()
    clock.advance(0.0035)              # reading, the policy and the safety layer take 3.5 ms
    backend.write(np.zeros(3))
    assert backend.dac_delay() == pytest.approx(0.0035)
    backend.read()
    clock.advance(0.0095)              # a late write counts at the bound
    backend.write(np.zeros(3))
    assert backend.dac_delay() == backend.max_dac_delay == pytest.approx(0.008)
    assert PortBackend(robot, io, 0, 0x300, clock).dac_delay() == pytest.approx(0.008)
    with pytest.raises(ValueError, match="max_dac_delay"):
        PortBackend(robot, io, 0, 0x300, clock, max_dac_delay=0.01)
    backend.zero()
    dac = bar.read_bytes()
    assert all(dac[2 * n] == 0x00 and dac[2 * n + 1] == 0x08 for n in range(4))
    assert port.read_bytes()[0x300:0x303] == bytes([3, 3, 3])  # x4 quadrature configured
    backend.close()


def test_the_emulated_backend_says_the_delay_its_dac_is_written_with(robot):
    """In simulated time the emulator's setting; paced, the write's measured offset into its
    period, which the emulator then applies (and the bridge's predictions count on)."""
    from hw_bridge.backends import EmulatedBackend
    from hw_bridge.realtime import ManualClock

    plant = Plant(robot)
    plant.reset(robot.home_pose)
    assert EmulatedBackend(robot, CardEmulator(plant, dac_delay=0.007)).dac_delay() == 0.007
    with pytest.raises(ValueError, match="dac_delay must lie in"):
        CardEmulator(plant, dac_delay=0.01)
    clock = ManualClock()
    paced = EmulatedBackend(robot, CardEmulator(plant, dac_delay=0.0), realtime=True,
                            clock=clock)
    paced.start(plant.q)
    paced.now()                      # the loop's schedule begins (the pacing clock's origin)
    paced.read()
    clock.advance(0.0042)
    paced.write(np.zeros(3))
    assert paced.dac_delay() == pytest.approx(0.0042)
    assert paced.emulator._write_time == pytest.approx(0.0042)
