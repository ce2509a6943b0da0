"""The PCI-1720 through comedi, against fakes of the library: one that does on the emulated
registers what the kernel driver does, one compiled from C behind the real ctypes binding;
and the PCL-833's ports through ioperm with a fake C library."""

from __future__ import annotations

import ctypes
import dataclasses
import errno
import shutil
import subprocess

import numpy as np
import pytest

from experiments.standard import tracking_reference
from hw_bridge.backends import CardBackend, EmulatedBackend
from hw_bridge.comedi import AREF_GROUND, COMEDI_SUBD_AO, ComediDAC, ComediError, LibComedi
from hw_bridge.emulator import CardEmulator
from hw_bridge.loop import START_POSE, run
from hw_bridge.ports import DevPortIO, IopermPortIO, PortOpenError, open_isa_ports
from hw_bridge.safety import SafetyConfig
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import Plant

P = RobotParams.default()
RANGES = [(0.0, 5.0), (0.0, 10.0), (-5.0, 5.0), (-10.0, 10.0)]


class KernelOnEmulator:
    """A :class:`~hw_bridge.comedi.ComediLibrary` doing what drivers/comedi/drivers/
    adv_pci1720.c does, on the emulated card's registers: range bits first (read-modify-write),
    then the low and the high byte."""

    def __init__(self, emulator: CardEmulator, driver: str = "adv_pci1720") -> None:
        self.emu, self.base, self.driver = emulator, emulator.pci_base, driver
        self.closed = 0

    def open(self, path):
        if path != "/dev/comedi0":
            raise ComediError(errno.ENOENT, f"comedi_open({path!r}): No such file or directory")
        self.emu.write8(self.base + 0x0F, 0)  # the driver's attach: synchronized mode off
        return object()

    def close(self, dev):
        self.closed += 1

    def driver_name(self, dev):
        return self.driver

    def subdevice_type(self, dev, subdevice):
        return COMEDI_SUBD_AO if subdevice == 0 else 5

    def n_channels(self, dev, subdevice):
        return 4

    def maxdata(self, dev, subdevice, channel):
        return 0x0FFF

    def range_volts(self, dev, subdevice, channel, range_index):
        return RANGES[range_index]

    def data_write(self, dev, subdevice, channel, range_index, aref, data):
        assert subdevice == 0 and aref == AREF_GROUND
        value = self.emu.read8(self.base + 0x08)
        value = (value & ~(3 << 2 * channel)) | (range_index << 2 * channel)
        self.emu.write8(self.base + 0x08, value)
        self.emu.write8(self.base + 2 * channel, data & 0xFF)
        self.emu.write8(self.base + 2 * channel + 1, (data >> 8) & 0xFF)


def test_comedi_dac_starts_the_card_at_0x800_and_writes_codes(robot):
    emu = CardEmulator(Plant(robot))
    dac = ComediDAC(KernelOnEmulator(emu), "/dev/comedi0", robot)
    dac.safe_start()
    assert [emu.channel_range(n) for n in range(4)] == [3, 3, 3, 3]
    np.testing.assert_array_equal(emu.output_volts, np.zeros(4))
    # the kernel's order from the power-on state: -10 V between the range write and the high
    # byte, two register writes per channel, no simulated time
    assert [(e.channel, e.volts, e.writes, e.held_s) for e in emu.unsafe_events] == [
        (n, -10.0, 2, 0.0) for n in range(4)]
    volts = np.array([0.5, -1.25, 2.0])
    dac.write_codes(sensors.volts_to_dac_code(robot, volts))
    np.testing.assert_array_equal(emu.output_volts[:3], sensors.dac_output(robot, volts))
    dac.zero()
    assert np.array_equal(emu.dac_codes, [0x800] * 4)
    with pytest.raises(ValueError, match=r"codes\[2\] = 4096"):
        dac.write_codes([0, 1, 4096])


def test_comedi_dac_refuses_a_device_that_is_not_the_pci1720(robot):
    emu = CardEmulator(Plant(robot))
    lib = KernelOnEmulator(emu, driver="ni_pcimio")
    with pytest.raises(ComediError, match="driver 'ni_pcimio', not 'adv_pci1720'"):
        ComediDAC(lib, "/dev/comedi0", robot).safe_start()
    assert lib.closed == 1
    with pytest.raises(ComediError, match="range 2 is \\[-5.0, 5.0\\] V, not \\+-10.0 V"):
        ComediDAC(KernelOnEmulator(emu), "/dev/comedi0", robot, range_index=2).safe_start()
    with pytest.raises(ComediError, match="/dev/comedi7.*No such file"):
        ComediDAC(KernelOnEmulator(emu), "/dev/comedi7", robot).safe_start()


def test_a_run_through_comedi_lands_the_platform(tmp_path):
    ref = dataclasses.replace(tracking_reference(P), duration=1.0)
    plant = Plant(P)
    plant.reset(ref.initial_pose())
    emu = CardEmulator(plant)

    class ComediBackend(EmulatedBackend):
        def __init__(self):
            CardBackend.__init__(self, P, emu, emu.pci_base, emu.pcl_base,
                                 dac=ComediDAC(KernelOnEmulator(emu), "/dev/comedi0", P))
            self.emulator, self.paced, self._clock0 = emu, False, None

    import baselines

    summary = run(baselines.make("paden_panja", params=P), ComediBackend(), ref,
                  safety=SafetyConfig(max_volts=10.0, max_slew=1e4), start=START_POSE)
    assert summary.ended == "completed" and summary.landed
    assert summary.stop_max_speed_m_s < 0.03
    assert np.array_equal(emu.dac_codes, [0x800] * 4)
    assert emu.plant.q.max() < P.slider_min + 1e-4


FAKE_LIBCOMEDI = r"""
#include <string.h>
#include <errno.h>
typedef struct { double min, max; unsigned int unit; } comedi_range;
static int dev_token, last_errno;
static unsigned int writes[64][5];
static int n_writes;
static comedi_range bipolar10 = {-10.0, 10.0, 0};
void *comedi_open(const char *path) {
    if (strcmp(path, "/dev/comedi0") != 0) { last_errno = ENOENT; return 0; }
    return &dev_token;
}
int comedi_close(void *dev) { return 0; }
const char *comedi_get_driver_name(void *dev) { return "adv_pci1720"; }
int comedi_get_subdevice_type(void *dev, unsigned int s) { return s == 0 ? 2 : 0; }
int comedi_get_n_channels(void *dev, unsigned int s) { return 4; }
unsigned int comedi_get_maxdata(void *dev, unsigned int s, unsigned int c) { return 4095; }
comedi_range *comedi_get_range(void *dev, unsigned int s, unsigned int c, unsigned int r) {
    return r == 3 ? &bipolar10 : 0;
}
int comedi_data_write(void *dev, unsigned int s, unsigned int c, unsigned int r,
                      unsigned int aref, unsigned int data) {
    if (n_writes >= 64) return -1;
    unsigned int row[5] = {s, c, r, aref, data};
    memcpy(writes[n_writes++], row, sizeof row);
    return 1;
}
int comedi_errno(void) { return last_errno; }
const char *comedi_strerror(int e) { return e == ENOENT ? "No such device" : "error"; }
int fake_writes(unsigned int *out) { memcpy(out, writes, sizeof writes); return n_writes; }
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler for the fake library")
def test_the_ctypes_binding_passes_comedis_arguments_through(tmp_path, robot):
    source, lib_path = tmp_path / "fake.c", tmp_path / "libfakecomedi.so"
    source.write_text(FAKE_LIBCOMEDI)
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib_path), str(source)], check=True)
    cdll = ctypes.CDLL(str(lib_path))
    lib = LibComedi(cdll)
    dac = ComediDAC(lib, "/dev/comedi0", robot)
    dac.safe_start()
    dac.write_codes([0x123, 0x800, 0xFFF])
    rows = (ctypes.c_uint * (64 * 5))()
    n = cdll.fake_writes(rows)
    written = [tuple(rows[5 * i:5 * i + 5]) for i in range(n)]
    assert written == [(0, c, 3, 0, 0x800) for c in range(4)] + [
        (0, 0, 3, 0, 0x123), (0, 1, 3, 0, 0x800), (0, 2, 3, 0, 0xFFF)]
    with pytest.raises(ComediError, match="comedi_open\\('/dev/comedi3'\\): No such device"):
        lib.open("/dev/comedi3")
    with pytest.raises(ComediError, match="cannot load .*install comedilib"):
        LibComedi.load(str(tmp_path / "missing.so"))


class FakeLibc:
    def __init__(self, grant: bool) -> None:
        self.grant, self.calls = grant, []

    def ioperm(self, base, size, on):
        self.calls.append((base.value, size.value, on))
        if self.grant:
            return 0
        ctypes.set_errno(errno.EPERM)
        return -1


def test_isa_ports_take_ioperm_where_granted_and_dev_port_otherwise(tmp_path, monkeypatch):
    refused = FakeLibc(grant=False)
    with pytest.raises(PortOpenError, match="ioperm\\(0x300, 16\\) refused"):
        IopermPortIO(0x300, libc=refused)
    with pytest.raises(PortOpenError, match="need x86-64"):
        IopermPortIO(0x300, libc=FakeLibc(True), machine="aarch64")
    fake_port = tmp_path / "port"
    fake_port.write_bytes(bytes(0x400))
    io = open_isa_ports(0x300, dev_port=str(fake_port), libc=refused)
    assert isinstance(io, DevPortIO) and io.read8(0x305) == 0
    granted = FakeLibc(grant=True)
    io = open_isa_ports(0x300, libc=granted)
    assert isinstance(io, IopermPortIO) and granted.calls == [(0x300, 16, 1)]
    # the instructions are never executed here: only ports the kernel granted are accepted
    with pytest.raises(ValueError, match="port 0x310 is outside the ports ioperm granted"):
        io.read8(0x310)
    with pytest.raises(ValueError, match="port 0x2FF"):
        io.write8(0x2FF, 0)
    io.close()
    assert granted.calls[-1] == (0x300, 16, 0)
