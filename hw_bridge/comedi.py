"""The PCI-1720 through comedi: Linux's own driver (``adv_pci1720``) instead of raw registers.

:class:`LibComedi` is a thin ctypes wrapper of ``libcomedi.so.0`` (Debian: ``libcomedi0``;
nothing to build), exposing the few calls the bridge makes as Python methods that raise
:class:`ComediError` with comedi's own message; tests stand a fake library with the same
methods behind it. :class:`ComediDAC` is the DAC driver on top (the same interface as
:class:`hw_bridge.cards.PCI1720`): subdevice 0, four channels, range index 3 (+-10 V), ground
reference, codes 0..4095 with 0x800 at 0 V. It checks all of that on the device before the
first write. The alternative, comedi's SWIG bindings (Debian's ``python3-comedilib``), works
from a virtual environment made with ``--system-site-packages``; this wrapper needs neither.

What the kernel driver does (drivers/comedi/drivers/adv_pci1720.c): at attach it clears the
synchronized mode and leaves the outputs as they are (JP5's hot-reset state); every write sets
the channel's range bits first (a read-modify-write of the range register), then the low and
the high byte (immediate mode: the output follows the high byte). From the power-on state a
first write of 0x800 on +-10 V therefore shows -10 V for the two port writes between the range
and the high byte, in the kernel, without a chance of being preempted by user space.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any, Protocol

from numpy.typing import ArrayLike

from hw_bridge.cards import checked_codes
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams

COMEDI_SUBD_AO = 2
AREF_GROUND = 0
PCI1720_DRIVER = "adv_pci1720"


class ComediError(OSError):
    """A comedi call failed; the message has comedi's own explanation."""


class ComediRange(ctypes.Structure):
    """comedilib's ``comedi_range``: min and max [unit], unit (0 = volts)."""

    _fields_ = [("min", ctypes.c_double), ("max", ctypes.c_double), ("unit", ctypes.c_uint)]


class ComediLibrary(Protocol):
    """The calls the bridge makes, as :class:`LibComedi` exposes them (a fake in tests)."""

    def open(self, path: str) -> Any: ...

    def close(self, dev: Any) -> None: ...

    def driver_name(self, dev: Any) -> str: ...

    def subdevice_type(self, dev: Any, subdevice: int) -> int: ...

    def n_channels(self, dev: Any, subdevice: int) -> int: ...

    def maxdata(self, dev: Any, subdevice: int, channel: int) -> int: ...

    def range_volts(self, dev: Any, subdevice: int, channel: int,
                    range_index: int) -> tuple[float, float]: ...

    def data_write(self, dev: Any, subdevice: int, channel: int, range_index: int, aref: int,
                   data: int) -> None: ...


class LibComedi:
    """libcomedi through ctypes (``LibComedi.load()``), or any object with its C functions."""

    def __init__(self, cdll: Any) -> None:
        self.c = cdll
        vp, ui = ctypes.c_void_p, ctypes.c_uint
        self._declare("comedi_open", vp, [ctypes.c_char_p])
        self._declare("comedi_close", ctypes.c_int, [vp])
        self._declare("comedi_get_driver_name", ctypes.c_char_p, [vp])
        self._declare("comedi_get_subdevice_type", ctypes.c_int, [vp, ui])
        self._declare("comedi_get_n_channels", ctypes.c_int, [vp, ui])
        self._declare("comedi_get_maxdata", ui, [vp, ui, ui])
        self._declare("comedi_get_range", ctypes.POINTER(ComediRange), [vp, ui, ui, ui])
        self._declare("comedi_data_write", ctypes.c_int, [vp, ui, ui, ui, ui, ui])
        self._declare("comedi_errno", ctypes.c_int, [])
        self._declare("comedi_strerror", ctypes.c_char_p, [ctypes.c_int])

    @classmethod
    def load(cls, name: str | None = None) -> LibComedi:
        """The system's libcomedi; :class:`ComediError` saying what to install otherwise."""
        path = name or ctypes.util.find_library("comedi") or "libcomedi.so.0"
        try:
            return cls(ctypes.CDLL(path, use_errno=True))
        except OSError as exc:
            raise ComediError(0, f"cannot load {path} ({exc}): install comedilib "
                                 "(Debian: apt-get install libcomedi0)") from exc

    def _declare(self, name: str, restype: Any, argtypes: list[Any]) -> None:
        fn = getattr(self.c, name)
        fn.restype, fn.argtypes = restype, argtypes

    def _error(self, what: str) -> ComediError:
        errno = int(self.c.comedi_errno())
        message = self.c.comedi_strerror(errno)
        text = message.decode() if isinstance(message, bytes) else str(message)
        return ComediError(errno, f"{what}: {text}")

    def open(self, path: str) -> Any:
        dev = self.c.comedi_open(path.encode())
        if not dev:
            raise self._error(f"comedi_open({path!r})")
        return dev

    def close(self, dev: Any) -> None:
        self.c.comedi_close(dev)

    def driver_name(self, dev: Any) -> str:
        name = self.c.comedi_get_driver_name(dev)
        return name.decode() if name else ""

    def subdevice_type(self, dev: Any, subdevice: int) -> int:
        return int(self.c.comedi_get_subdevice_type(dev, subdevice))

    def n_channels(self, dev: Any, subdevice: int) -> int:
        n = int(self.c.comedi_get_n_channels(dev, subdevice))
        if n < 0:
            raise self._error(f"comedi_get_n_channels(subdevice {subdevice})")
        return n

    def maxdata(self, dev: Any, subdevice: int, channel: int) -> int:
        return int(self.c.comedi_get_maxdata(dev, subdevice, channel))

    def range_volts(self, dev: Any, subdevice: int, channel: int,
                    range_index: int) -> tuple[float, float]:
        rng = self.c.comedi_get_range(dev, subdevice, channel, range_index)
        if not rng:
            raise self._error(f"comedi_get_range(subdevice {subdevice}, channel {channel}, "
                              f"range {range_index})")
        return float(rng.contents.min), float(rng.contents.max)

    def data_write(self, dev: Any, subdevice: int, channel: int, range_index: int, aref: int,
                   data: int) -> None:
        if self.c.comedi_data_write(dev, subdevice, channel, range_index, aref, data) < 0:
            raise self._error(f"comedi_data_write(channel {channel}, data {data})")


class ComediDAC:
    """The PCI-1720's four outputs through comedi (``device``, e.g. ``/dev/comedi0``)."""

    N_CHANNELS = 4
    N_USED = 3

    def __init__(self, lib: ComediLibrary, device: str, params: RobotParams,
                 subdevice: int = 0, range_index: int = 3) -> None:
        self.lib, self.device, self.params = lib, device, params
        self.subdevice, self.range_index = subdevice, range_index
        self.zero_code = sensors.dac_zero_code(params)
        self.max_code = (1 << params.dac_bits) - 1
        self.dev: Any = None
        self.started = False

    def _open(self) -> None:
        if self.dev is not None:
            return
        lib, sd = self.lib, self.subdevice
        dev = lib.open(self.device)
        problems = []
        driver = lib.driver_name(dev)
        if driver != PCI1720_DRIVER:
            problems.append(f"driver {driver!r}, not {PCI1720_DRIVER!r}")
        if lib.subdevice_type(dev, sd) != COMEDI_SUBD_AO:
            problems.append(f"subdevice {sd} is not an analog output")
        elif lib.n_channels(dev, sd) != self.N_CHANNELS:
            problems.append(f"subdevice {sd} has {lib.n_channels(dev, sd)} channels, not 4")
        else:
            if lib.maxdata(dev, sd, 0) != self.max_code:
                problems.append(f"maxdata {lib.maxdata(dev, sd, 0)}, not {self.max_code}")
            lo, hi = lib.range_volts(dev, sd, 0, self.range_index)
            if (lo, hi) != (-self.params.dac_range, self.params.dac_range):
                problems.append(f"range {self.range_index} is [{lo}, {hi}] V, not +-"
                                f"{self.params.dac_range} V")
        if problems:
            lib.close(dev)
            raise ComediError(0, f"{self.device} is not the PCI-1720 the bridge expects: "
                                 + "; ".join(problems))
        self.dev = dev

    def _write(self, channel: int, code: int) -> None:
        self.lib.data_write(self.dev, self.subdevice, channel, self.range_index, AREF_GROUND,
                            code)

    def safe_start(self) -> None:
        """Check the device, then 0x800 on +-10 V to all four channels."""
        self._open()
        for n in range(self.N_CHANNELS):
            self._write(n, self.zero_code)
        self.started = True

    def resume(self) -> None:
        """Take over a device another process started (checks it, writes nothing)."""
        self._open()
        self.started = True

    def write_codes(self, codes: ArrayLike) -> None:
        if not self.started:
            raise RuntimeError("ComediDAC.write_codes() before safe_start()")
        for n, v in enumerate(checked_codes(codes, self.N_USED, self.max_code)):
            self._write(n, v)

    def zero(self) -> None:
        """0x800 (0 V) to all four channels."""
        self._open()
        for n in range(self.N_CHANNELS):
            self._write(n, self.zero_code)

    def close(self) -> None:
        if self.dev is not None:
            self.lib.close(self.dev)
            self.dev = None
