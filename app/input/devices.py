"""The 3Dconnexion device table and the choice of HID interface.

Devices are matched by USB vendor and product ID only. The product string is never used: with
the libusb backend of the `hid` wheel, a device the user may not open still enumerates, but with
an empty product string (Isaac Lab PR #7498), so matching by name would hide a permission problem
behind "no device found". Sources for every row: ``shared/notes/spacemouse-hid.md`` §4.1.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from app.input.transport import HidDeviceInfo

VID_LOGITECH = 0x046D  # Logitech-era 3Dconnexion devices
VID_3DCONNEXION = 0x256F

# HID usage page 1 (Generic Desktop), usage 8 (Multi-axis Controller): the interface that carries
# the six axes. The Universal Receiver exposes several interfaces with one VID:PID (PySpaceMouse
# #49), so the first enumerated one is often the wrong one.
USAGE_PAGE_GENERIC_DESKTOP = 0x01
USAGE_MULTI_AXIS_CONTROLLER = 0x08

Layout = Literal["split", "combined"]


@dataclass(frozen=True)
class DeviceSpec:
    """One supported 6-DOF device.

    Attributes:
        vid, pid: USB vendor and product ID.
        name: human-readable model name (for status messages only, never for matching).
        layout: ``"split"``: translation in report 1 and rotation in report 2, 7 bytes each;
            ``"combined"``: all six axes in one 13-byte report 1. The parser also tells the two
            apart by length, so a mislabelled row still parses; the table documents the model.
    """

    vid: int
    pid: int
    name: str
    layout: Layout

    @property
    def vid_pid(self) -> str:
        """``"256F:C635"``-style label."""
        return f"{self.vid:04X}:{self.pid:04X}"


KNOWN_DEVICES: tuple[DeviceSpec, ...] = (
    DeviceSpec(VID_LOGITECH, 0xC625, "SpacePilot", "split"),
    DeviceSpec(VID_LOGITECH, 0xC626, "SpaceNavigator", "split"),
    DeviceSpec(VID_LOGITECH, 0xC627, "SpaceExplorer", "split"),
    DeviceSpec(VID_LOGITECH, 0xC628, "SpaceNavigator for Notebooks", "split"),
    DeviceSpec(VID_LOGITECH, 0xC629, "SpacePilot Pro", "split"),
    DeviceSpec(VID_LOGITECH, 0xC62B, "SpaceMouse Pro", "split"),
    DeviceSpec(VID_3DCONNEXION, 0xC62E, "SpaceMouse Wireless (cable)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC62F, "SpaceMouse Wireless (receiver)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC631, "SpaceMouse Pro Wireless (cable)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC632, "SpaceMouse Pro Wireless (receiver)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC633, "SpaceMouse Enterprise", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC635, "SpaceMouse Compact", "split"),
    DeviceSpec(VID_3DCONNEXION, 0xC638, "SpaceMouse Pro Wireless (Bluetooth)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC63A, "SpaceMouse Wireless (Bluetooth)", "combined"),
    DeviceSpec(VID_3DCONNEXION, 0xC652, "3Dconnexion Universal Receiver", "combined"),
)

KNOWN_VIDS: tuple[int, ...] = (VID_LOGITECH, VID_3DCONNEXION)


def find_spec(vid: int, pid: int, table: Iterable[DeviceSpec] = KNOWN_DEVICES) -> DeviceSpec | None:
    """The table row for a VID:PID, or None."""
    for spec in table:
        if spec.vid == vid and spec.pid == pid:
            return spec
    return None


def _interface_rank(info: HidDeviceInfo) -> tuple[int, int]:
    """Sort key: the multi-axis interface first; then interfaces that report no usage at all
    (some backends leave usage 0), then everything else; ties by interface number."""
    if info.usage_page == USAGE_PAGE_GENERIC_DESKTOP and info.usage == USAGE_MULTI_AXIS_CONTROLLER:
        rank = 0
    elif info.usage_page == 0 and info.usage == 0:
        rank = 1
    else:
        rank = 2
    return rank, info.interface_number


def choose_device(
    found: Iterable[HidDeviceInfo], table: Iterable[DeviceSpec] = KNOWN_DEVICES
) -> tuple[DeviceSpec, HidDeviceInfo] | None:
    """Pick the device and interface to open from an enumeration.

    Known devices are taken in table order. Of a device's interfaces, the one with usage page 1 /
    usage 8 wins; an interface that declares some *other* usage (a receiver's keyboard or mouse
    interface) is taken only when it is the device's only interface.

    Returns:
        ``(spec, interface)`` or None when no known device is present.
    """
    found = list(found)
    for spec in table:
        candidates = [i for i in found if i.vendor_id == spec.vid and i.product_id == spec.pid]
        if not candidates:
            continue
        candidates.sort(key=_interface_rank)
        best = candidates[0]
        if _interface_rank(best)[0] == 2 and len(candidates) > 1:
            continue  # several interfaces, none of them the multi-axis one: do not guess
        return spec, best
    return None
