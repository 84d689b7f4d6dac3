"""Control lock and access token rules (no browser, no server)."""

from __future__ import annotations

from app.ui.control import AccessGate, ControlArbiter, is_loopback


def test_one_holder_take_release_and_disconnect() -> None:
    arb = ControlArbiter()
    seen: list[int | None] = []
    arb.on_change(seen.append)
    assert arb.take(1)[0] and arb.is_holder(1)
    granted, message = arb.take(2)
    assert not granted and "Client 1" in message and arb.holder == 1
    assert not arb.release(2)[0] and arb.holder == 1
    assert arb.release(1)[0] and arb.holder is None
    assert arb.take(2)[0]
    arb.client_left(1)  # a watcher leaving changes nothing
    assert arb.holder == 2
    arb.client_left(2)
    assert arb.holder is None
    assert seen == [1, None, 2, None]


def test_token_required_beyond_loopback_only() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert not AccessGate.for_host("127.0.0.1").required
    gate = AccessGate.for_host("0.0.0.0")
    assert gate.required and gate.token and len(gate.token) >= 12
    assert not gate.is_admitted(3)
    assert not gate.admit(3, "wrong")
    assert not gate.is_admitted(3)
    assert gate.admit(3, f"  {gate.token} ")
    assert gate.is_admitted(3)
    gate.forget(3)
    assert not gate.is_admitted(3)
