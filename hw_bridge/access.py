"""How a process reaches the robot's cards: one description, opened by whichever process needs
them (the loop, the supervisor after a takeover, commissioning).

* emulated: the card server's address (:mod:`hw_bridge.card_server`);
* ``devport``: the PCI-1720's registers through its sysfs resource file;
* ``comedi``: the PCI-1720 through the kernel's comedi driver (:mod:`hw_bridge.comedi`);

and for both real ones the PCL-833's 16 ports through ``ioperm`` or ``/dev/port``
(``isa_access``: "auto" takes ioperm where the kernel grants it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hw_bridge.backends import EmulatedBackend, PortBackend, SplitPortIO
from hw_bridge.card_server import RemoteCards, ServerAddress
from hw_bridge.ownership import CardLock
from hw_bridge.ports import DevPortIO, PortIO, SysfsResourceIO, open_isa_ports
from prs3_env.robot.params import RobotParams

ISA_ACCESS = ("auto", "ioperm", "devport")


def isa_ports(base: int, how: str = "auto") -> PortIO:
    """The PCL-833's ports at ``base``: "ioperm", "devport" (/dev/port) or "auto" (the first
    where the kernel grants it, else the second)."""
    from hw_bridge.ports import IopermPortIO

    if how not in ISA_ACCESS:
        raise ValueError(f"isa_access must be one of {ISA_ACCESS}, got {how!r}")
    if how == "ioperm":
        return IopermPortIO(base)
    if how == "devport":
        return DevPortIO()
    return open_isa_ports(base)


@dataclass(frozen=True)
class CardAccess:
    """How to reach the cards: ``server`` (emulated), or the real ones by ``pci_resource``
    (registers) or ``comedi_device``, with the PCL-833 at ``pcl_base`` through
    ``isa_access``; ``paced``: deadlines on the wall clock; ``owner``: the lock on these cards
    (:mod:`hw_bridge.ownership`), co-held by every process this description is handed to."""

    paced: bool
    server: ServerAddress | None = None
    pci_resource: str | None = None
    comedi_device: str | None = None
    pcl_base: int = 0x300
    isa_access: str = "auto"
    owner: CardLock | None = field(default=None, compare=False, repr=False)

    def open(self, params: RobotParams) -> EmulatedBackend | PortBackend:
        """A backend on these cards (nothing written to them yet)."""
        if self.server is not None:
            return EmulatedBackend(params, RemoteCards(self.server), realtime=self.paced)
        pcl = isa_ports(self.pcl_base, self.isa_access)
        if self.comedi_device is not None:
            from hw_bridge.comedi import ComediDAC, LibComedi

            dac = ComediDAC(LibComedi.load(), self.comedi_device, params)
            return PortBackend(params, pcl, 0, self.pcl_base, dac=dac)
        if self.pci_resource is None:
            raise ValueError("CardAccess needs a card server, a PCI resource or a comedi device")
        io = SplitPortIO(SysfsResourceIO(self.pci_resource), pcl, self.pcl_base)
        return PortBackend(params, io, 0, self.pcl_base)
