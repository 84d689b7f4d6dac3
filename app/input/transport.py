"""The thin transport under the SpaceMouse driver: enumerate, open, read, close.

Two implementations:

* `HidapiBackend`: the real thing, over the ``hid`` module of the hidapi 0.15 wheel (libusb
  backend; ``module="hidraw"`` selects the wheel's hidraw-backend module instead).
* `FakeHidBackend`: an in-memory device that replays byte-exact reports and can be unplugged and
  replugged mid-stream, for tests and demos (these machines have no ``/dev/uhid``, so no virtual
  HID device can be made; ``shared/notes/stack-recipes.md`` §5).

Errors are specific: `PermissionDeniedError` says how to install the udev rule,
`DeviceBusyError` names the usual culprits, `DeviceGoneError` means the device vanished.
"""

from __future__ import annotations

import importlib
import os
import re
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

UDEV_RULE_FILE = "udev/99-spacemouse.rules"
UDEV_HINT = (
    f"install the repo's udev rule: sudo cp {UDEV_RULE_FILE} /etc/udev/rules.d/ && "
    "sudo udevadm control --reload-rules && sudo udevadm trigger, then replug the device "
    "(README, 'SpaceMouse access on Linux')"
)


@dataclass(frozen=True)
class HidDeviceInfo:
    """One enumerated HID interface (the fields of ``hid.enumerate()`` this app uses).

    Attributes:
        path: backend-specific path to open (libusb: ``"bus-ports:config.interface"`` or
            ``"bbbb:dddd:ii"``; hidraw: ``"/dev/hidrawN"``).
        product_string: as enumerated; empty when the libusb backend may not open the device.
    """

    path: bytes
    vendor_id: int
    product_id: int
    usage_page: int = 0
    usage: int = 0
    interface_number: int = -1
    product_string: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-safe dict (the path as latin-1 text), for recordings."""
        return {
            "path": self.path.decode("latin-1"),
            "vendor_id": self.vendor_id,
            "product_id": self.product_id,
            "usage_page": self.usage_page,
            "usage": self.usage,
            "interface_number": self.interface_number,
            "product_string": self.product_string,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> HidDeviceInfo:
        return cls(**{**d, "path": str(d["path"]).encode("latin-1")})


class TransportError(OSError):
    """Base class: the device could not be opened or read."""


class DeviceGoneError(TransportError):
    """A read failed: the device was unplugged or reset."""


class PermissionDeniedError(TransportError):
    """The device is present but this user may not open it."""


class DeviceBusyError(TransportError):
    """The device is present and accessible on disk but would not open."""


class Transport(Protocol):
    """An open HID interface."""

    def read(self, size: int, timeout_ms: int) -> bytes:
        """One input report (report ID first), or ``b""`` when none arrived within the timeout.

        Raises:
            DeviceGoneError: the device vanished or the read failed.
        """
        ...

    def close(self) -> None:
        """Release the device; safe to call twice."""
        ...


class HidBackend(Protocol):
    """Finds and opens HID interfaces."""

    def enumerate(self, vendor_ids: Iterable[int]) -> list[HidDeviceInfo]:
        """Every HID interface of the given vendors that is present now."""
        ...

    def open(self, info: HidDeviceInfo) -> Transport:
        """Open one interface.

        Raises:
            PermissionDeniedError, DeviceBusyError: with a message saying what to do.
        """
        ...


# ---------------------------------------------------------------------------------------- hidapi


class _HidapiTransport:
    def __init__(self, device: Any, info: HidDeviceInfo) -> None:
        self._device = device
        self._info = info

    def read(self, size: int, timeout_ms: int) -> bytes:
        if self._device is None:
            raise DeviceGoneError("device is closed")
        try:
            data = self._device.read(size, timeout_ms)
        except (OSError, ValueError) as exc:
            raise DeviceGoneError(f"read from {self._info.path!r} failed: {exc}") from exc
        return bytes(data)

    def close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            try:
                device.close()
            except (OSError, ValueError):
                pass  # already gone; closing is best effort


class HidapiBackend:
    """Real HID access through the hidapi wheel.

    Args:
        module: ``"hid"`` (libusb backend, the default the notes measured) or ``"hidraw"``.
    """

    def __init__(self, module: str = "hid") -> None:
        self._hid = importlib.import_module(module)
        self.module = module

    def enumerate(self, vendor_ids: Iterable[int]) -> list[HidDeviceInfo]:
        out: list[HidDeviceInfo] = []
        for vid in vendor_ids:
            for d in self._hid.enumerate(vid, 0):
                out.append(
                    HidDeviceInfo(
                        path=bytes(d.get("path") or b""),
                        vendor_id=int(d.get("vendor_id", 0)),
                        product_id=int(d.get("product_id", 0)),
                        usage_page=int(d.get("usage_page", 0) or 0),
                        usage=int(d.get("usage", 0) or 0),
                        interface_number=int(d.get("interface_number", -1)),
                        product_string=str(d.get("product_string") or ""),
                    )
                )
        return out

    def open(self, info: HidDeviceInfo) -> Transport:
        device = self._hid.device()
        try:
            device.open_path(info.path)
        except (OSError, ValueError) as exc:
            raise open_error(info, exc) from exc
        return _HidapiTransport(device, info)


def open_error(info: HidDeviceInfo, exc: BaseException) -> TransportError:
    """Turn hidapi's bare ``OSError('open failed')`` into an error that says what to do.

    hidapi does not pass errno through, so the device node is checked here: no read/write access
    to it, or (libusb backend) an empty product string at enumeration, means permissions.
    """
    label = f"{info.vendor_id:04X}:{info.product_id:04X}"
    node = device_node(info.path)
    denied = node is not None and node.exists() and not os.access(node, os.R_OK | os.W_OK)
    if denied or (node is None and not info.product_string):
        where = f" on {node}" if node is not None else ""
        return PermissionDeniedError(
            f"SpaceMouse {label} is present but may not be opened{where} (permission denied): {UDEV_HINT}"
        )
    return DeviceBusyError(
        f"SpaceMouse {label} is present but would not open ({exc}); another program may hold it: "
        "stop spacenavd (sudo systemctl stop spacenavd) or, on macOS, quit 3DconnexionHelper; "
        "else replug the device"
    )


_LIBUSB_OLD = re.compile(rb"^([0-9a-fA-F]{4}):([0-9a-fA-F]{4}):[0-9a-fA-F]{2}$")
_LIBUSB_NEW = re.compile(rb"^(\d+-[\d.]+):\d+\.\d+$")


def device_node(path: bytes) -> Path | None:
    """The device file behind a hidapi path, when it can be worked out, else None."""
    if path.startswith(b"/dev/"):
        return Path(path.decode("latin-1"))
    if m := _LIBUSB_OLD.match(path):
        return Path(f"/dev/bus/usb/{int(m[1], 16):03d}/{int(m[2], 16):03d}")
    if m := _LIBUSB_NEW.match(path):
        sysfs = Path("/sys/bus/usb/devices") / m[1].decode()
        try:
            bus = int((sysfs / "busnum").read_text())
            dev = int((sysfs / "devnum").read_text())
        except (OSError, ValueError):
            return None
        return Path(f"/dev/bus/usb/{bus:03d}/{dev:03d}")
    return None


# ------------------------------------------------------------------------------------------ fake


class FakeDevice:
    """A device of `FakeHidBackend`: queue reports, unplug and replug it.

    Args:
        info: what it enumerates as.
        permission_denied: opening raises `PermissionDeniedError` (as without the udev rule).
    """

    def __init__(self, info: HidDeviceInfo, *, permission_denied: bool = False) -> None:
        self.info = info
        self.permission_denied = permission_denied
        self.plugged = True
        self.opened = 0
        self._pending: deque[bytes] = deque()
        self._fail_reads = 0

    def send(self, *reports: bytes | bytearray | Iterable[int]) -> None:
        """Queue reports exactly as the device would send them (report ID first)."""
        self._pending.extend(bytes(r) for r in reports)

    def unplug(self) -> None:
        """Vanish: reads fail, enumeration no longer lists it, queued reports are lost."""
        self.plugged = False
        self._pending.clear()

    def replug(self) -> None:
        self.plugged = True

    def fail_next_reads(self, n: int = 1) -> None:
        """Make the next n reads fail while staying plugged (a glitch or a USB reset)."""
        self._fail_reads += n

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _read(self, size: int) -> bytes:
        if not self.plugged:
            raise DeviceGoneError("fake device unplugged")
        if self._fail_reads:
            self._fail_reads -= 1
            raise DeviceGoneError("fake device read error")
        return self._pending.popleft()[:size] if self._pending else b""


class _FakeTransport:
    def __init__(self, device: FakeDevice) -> None:
        self._device: FakeDevice | None = device

    def read(self, size: int, timeout_ms: int) -> bytes:
        if self._device is None:
            raise DeviceGoneError("fake transport is closed")
        return self._device._read(size)

    def close(self) -> None:
        self._device = None


class FakeHidBackend:
    """An in-memory HID bus holding `FakeDevice` objects."""

    def __init__(self, devices: Iterable[FakeDevice] = ()) -> None:
        self.devices = list(devices)
        self.enumerations = 0

    @classmethod
    def single(
        cls,
        vid: int = 0x256F,
        pid: int = 0xC635,
        *,
        usage_page: int = 1,
        usage: int = 8,
        permission_denied: bool = False,
    ) -> tuple[FakeHidBackend, FakeDevice]:
        """A bus with one device (default a SpaceMouse Compact on its multi-axis interface)."""
        info = HidDeviceInfo(
            path=f"fake:{vid:04x}:{pid:04x}:0".encode(),
            vendor_id=vid,
            product_id=pid,
            usage_page=usage_page,
            usage=usage,
            interface_number=0,
            product_string="" if permission_denied else "fake SpaceMouse",
        )
        device = FakeDevice(info, permission_denied=permission_denied)
        return cls([device]), device

    def enumerate(self, vendor_ids: Iterable[int]) -> list[HidDeviceInfo]:
        self.enumerations += 1
        vids = set(vendor_ids)
        return [d.info for d in self.devices if d.plugged and d.info.vendor_id in vids]

    def open(self, info: HidDeviceInfo) -> Transport:
        for d in self.devices:
            if d.info == info and d.plugged:
                if d.permission_denied:
                    raise PermissionDeniedError(
                        f"SpaceMouse {info.vendor_id:04X}:{info.product_id:04X} is present but "
                        f"may not be opened (permission denied): {UDEV_HINT}"
                    )
                d.opened += 1
                return _FakeTransport(d)
        raise DeviceBusyError(f"fake device {info.path!r} is not present")
