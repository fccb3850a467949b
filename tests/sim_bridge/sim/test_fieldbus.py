"""The channel: one packet per propagated update (plus acknowledgements), latched delivery,
and bandwidth in bits over the channel's capacity."""

import pytest

from lom.control import ControlModel
from lom.errors import NotFound, ReadOnly
from sim_bridge.sim import bandwidth
from sim_bridge.sim.clock import Clock
from sim_bridge.sim.fieldbus import TP_FT10_BIT_RATE, Bus, Channel


def control(*variables: dict) -> ControlModel:
    return ControlModel.model_validate(
        {"blocks": [{"name": "b", "network_variables": list(variables)}]}
    )


def out(name: str, *targets: tuple[str, str], service: str = "unacknowledged") -> dict:
    return {
        "name": name,
        "direction": "out",
        "type": "SNVT_angle_deg",
        "service": service,
        "connections": [{"node": n, "nv": v} for n, v in targets],
    }


def inp(name: str) -> dict:
    return {"name": name, "direction": "in", "type": "SNVT_angle_deg"}


def bus(service: str = "unacknowledged", **channel: int) -> Bus:
    return Bus(
        {
            "a": control(
                out("nvoX", ("b", "nviX"), ("c", "nviX"), service=service), out("nvoFree")
            ),
            "b": control(inp("nviX")),
            "c": control(inp("nviX")),
        },
        Clock(0.01),
        Channel(**channel),
    )


def test_an_update_is_one_packet_that_reaches_every_target_at_the_end_of_the_tick():
    b = bus()
    x, bx, cx = b.index("a", "nvoX"), b.index("b", "nviX"), b.index("c", "nviX")

    b.publish(x, 12.3)
    assert b.values[bx] == 0.0  # latched: not before the tick ends
    b.deliver()

    assert b.values[bx] == b.values[cx] == pytest.approx(12.3, abs=0.01)
    assert len(b.log_ticks) == 1


def test_an_unchanged_value_is_not_sent_again_unless_asked():
    b = bus()
    x = b.index("a", "nvoX")
    b.publish(x, 5.0)
    b.publish(x, 5.005)  # below SNVT_angle_deg's 0.02 degree resolution
    b.publish(x, 5.0, always=True)
    assert len(b.log_ticks) == 2


def test_acknowledged_service_adds_one_packet_per_target():
    b = bus(service="acknowledged")
    b.publish(b.index("a", "nvoX"), 1.0)
    assert list(b.log_acks) == [0, 1, 1]


def test_an_unbound_output_stays_on_its_node():
    b = bus()
    b.publish(b.index("a", "nvoFree"), 3.0)
    assert len(b.log_ticks) == 0


def test_a_minimum_send_time_holds_updates_back_and_sends_the_latest():
    b = bus()
    x, bx = b.index("a", "nvoX"), b.index("b", "nviX")
    b.throttle(x, 0.05)  # five ticks
    for k in range(10):
        b.publish(x, float(k))
        b.deliver()
        b.clock.advance()
    sent = [t for t in b.log_ticks]
    assert sent == [0, 5]
    assert b.values[bx] == 5.0
    for _ in range(5):
        b.deliver()
        b.clock.advance()
    assert list(b.log_ticks) == [0, 5, 10]  # the held 9.0 went out when the time was up
    assert b.values[bx] == 9.0


def test_a_tool_writes_inputs_only():
    b = bus()
    b.write("b", "nviX", 4.0)
    b.deliver()
    assert b.values[b.index("b", "nviX")] == 4.0
    with pytest.raises(ReadOnly):
        b.write("a", "nvoX", 1.0)
    with pytest.raises(NotFound):
        b.write("b", "nviNothing", 1.0)


def test_a_fetch_is_a_request_and_a_response():
    b = bus()
    b.fetch(b.index("c", "nviX"))
    assert len(b.log_ticks) == 2


def test_utilisation_is_bits_over_the_channels_capacity():
    b = bus(packet_bits=143)
    x = b.index("a", "nvoX")
    for tick in range(200):  # two seconds, 21 updates in the first, 0 in the second
        if tick <= 20:
            b.publish(x, float(tick))
        b.deliver()
        b.clock.advance()

    report = bandwidth.report(b, window_s=1.0)

    assert [w.packets for w in report.windows] == [21, 0]
    assert report.windows[0].utilisation_pct == pytest.approx(100 * 21 * 143 / TP_FT10_BIT_RATE)
    assert report.total.packets_per_s == pytest.approx(10.5)
    assert report.peak_pct == report.windows[0].utilisation_pct
    assert report.by_node["a"].packets == 21
    assert set(report.by_variable) == {"a/nvoX"}


def test_a_long_run_forgets_old_packets_and_reports_the_rest():
    b = bus()
    x = b.index("a", "nvoX")
    for tick in range(300):
        b.publish(x, float(tick))
        b.deliver()
        b.clock.advance()
    assert b.forget_before(100) == 100
    assert b.log_ticks[0] == 100
    report = bandwidth.report(b, 1.0, since_s=1.0)
    assert report.total.packets == 199  # tick 100 closes the first second; 101 to 299 remain


def test_each_tick_falls_in_exactly_one_window():
    """Ticks run from 1: window k holds ticks k * w + 1 to (k + 1) * w."""
    b = bus()
    x = b.index("a", "nvoX")
    for _ in range(250):
        b.clock.advance()
        b.publish(x, float(b.clock.tick))
        b.deliver()
    report = bandwidth.report(b, window_s=1.0)
    assert [w.packets for w in report.windows] == [100, 100, 50]
    assert sum(w.packets for w in report.windows) == report.total.packets == 250
