"""Link health statistics and bands (supervision/link_health.py): pure, with the time passed in."""

from __future__ import annotations

import math

import pytest

from bpe_quadrotor_ros.supervision.link_health import (
    FAIL,
    MIN_FRAMES,
    PACKET_LOSS_BAND,
    PASS,
    WARN,
    WINDOW_S,
    BandWatch,
    EventRate,
    LinkHealth,
    LinkStats,
    LinkWatch,
    MocapMeter,
    RoundTrip,
    SequenceLoss,
    judge,
    mocap_rate_band,
    out_of_band_key,
    setpoint_rate_band,
)

pytestmark = pytest.mark.unit


def test_band_levels_and_texts() -> None:
    band = mocap_rate_band(100.0)
    assert [band.level(v) for v in (100.0, 81.0, 79.0, 50.0, 24.0, 121.0)] == [PASS, PASS, WARN, WARN, FAIL, WARN]
    assert band.level(math.nan) is None
    assert band.wanted() == "80 .. 120 Hz"
    assert PACKET_LOSS_BAND.show(0.102) == "10.2 %" and PACKET_LOSS_BAND.wanted() == "<= 2 %"
    assert PACKET_LOSS_BAND.level(0.1) == WARN and PACKET_LOSS_BAND.level(0.25) == FAIL
    sp = setpoint_rate_band(33.0)
    assert sp.level(33.0) == PASS and sp.level(20.0) == WARN and sp.level(1.0) == FAIL


def frames(loss: SequenceLoss, seqs: list[int], t0: float = 0.0, dt: float = 0.01) -> float:
    t = t0
    for s in seqs:
        loss.frame(s, t)
        t += dt
    return t


def test_sequence_loss_counts_gaps_across_the_wrap() -> None:
    loss = SequenceLoss()
    t = frames(loss, [k % 256 for k in range(200, 500)])  # wraps at 256, nothing missing
    assert loss.loss(t) == (0.0, 300)
    every_tenth_lost = [k % 256 for k in range(500, 1100) if k % 10]
    t = frames(loss, every_tenth_lost, t + WINDOW_S)  # the window then holds only these
    value, n = loss.loss(t)
    assert n >= MIN_FRAMES and value == pytest.approx(0.1, abs=0.01)
    assert loss.missing == 60


def test_duplicates_and_reordering_are_not_loss() -> None:
    loss = SequenceLoss()
    seqs = []
    for k in range(0, 100, 2):  # pairs swapped: 1, 0, 3, 2, ... and every frame twice
        seqs += [k + 1, k + 1, k, k]
    t = frames(loss, seqs)
    assert loss.loss(t)[0] == 0.0 and loss.missing == 0


def test_too_few_frames_are_not_judged_and_old_windows_are_forgotten() -> None:
    loss = SequenceLoss()
    frames(loss, [0, 5, 10])
    assert math.isnan(loss.loss(1.0)[0])
    t = frames(loss, list(range(11, 200)), 1.0)
    assert loss.loss(t)[0] > 0.0
    t = frames(loss, [k % 256 for k in range(200, 900)], t + 10.0)  # ten seconds later, no gap
    assert loss.loss(t)[0] == 0.0


def test_round_trip_pairs_only_its_own_requests() -> None:
    rt = RoundTrip()
    a = rt.request(1.0)
    b = rt.request(2.0)
    assert rt.answer(0, a, 1.1) is None  # tc1 == 0: a request of PX4's own, not an answer
    assert rt.answer(123, 999, 1.1) is None  # not ours
    assert rt.answer(123, a, 1.05) == pytest.approx(0.05)
    assert rt.answer(123, a, 1.06) is None  # answered already
    assert rt.answer(123, b, 2.2) == pytest.approx(0.2)
    med, worst, n = rt.stats(2.2)
    assert n == 2 and worst == pytest.approx(0.2) and med == pytest.approx(0.2)
    assert rt.stats(2.2 + WINDOW_S + 1.0)[2] == 0
    c = rt.request(3.0)
    rt.cancel(c)
    assert rt.answer(1, c, 3.1) is None and rt.requests == 2


def test_event_rate_and_window() -> None:
    r = EventRate()
    assert math.isnan(r.rate(0.0))
    for k in range(600):  # 100 Hz for 6 s
        r.add(k * 0.01)
    assert r.rate(6.0) == pytest.approx(100.0, rel=0.05) and r.covers_window(6.0)
    assert not EventRate().covers_window(1.0)


def test_link_health_setpoint_rate_per_stream_and_estimated_reception() -> None:
    h = LinkHealth()
    seq = 0
    for k in range(700):  # 7 s: setpoints at 33 Hz, vehicle frames at 100 Hz with every 10th lost
        t = k * 0.01
        if k % 10:
            h.on_frame(seq % 256, t)
        seq += 1
        if k % 3 == 0:
            h.on_setpoint(t)
    s = h.stats(7.0)
    assert s.packet_loss == pytest.approx(0.1, abs=0.02)
    assert s.setpoint_hz == pytest.approx(33.3, rel=0.05) and s.streaming_s >= WINDOW_S
    assert s.setpoint_rx_hz == pytest.approx(s.setpoint_hz * (1 - s.packet_loss))
    stopped = h.stats(9.0)  # no setpoint for 2 s: no stream, its rate is not a rate
    assert math.isnan(stopped.setpoint_hz) and stopped.streaming_s == 0.0


def test_mocap_meter_counts_samples_and_ages() -> None:
    m = MocapMeter()
    for k in range(1, 601):  # the tick sees 3 new samples every 30 ms, the newest 2 ms old
        if k % 3 == 0:
            m.update(k * 0.01, k, 0.002 + (0.01 if k == 300 else 0.0))
    assert m.rate.rate(6.0) == pytest.approx(100.0, rel=0.05)
    med, worst = m.take_ages()
    assert med == pytest.approx(0.002) and worst == pytest.approx(0.012)
    assert all(math.isnan(x) for x in m.take_ages())


def test_band_watch_lines_on_leaving_coming_back_and_reminders() -> None:
    w = BandWatch(repeat_s=10.0)
    bad = judge([(PACKET_LOSS_BAND, 0.1)])
    good = judge([(PACKET_LOSS_BAND, 0.0)])
    assert w.update(0.0, good) == []
    first = w.update(1.0, bad)
    assert [lv for lv, _ in first] == [WARN] and "packet_loss 10.0 %" in first[0][1]
    assert w.update(2.0, bad) == [] and w.out_of_band == {"packet_loss": WARN}
    assert len(w.update(11.5, bad)) == 1  # reminder
    assert [lv for lv, _ in w.update(12.0, judge([(PACKET_LOSS_BAND, 0.3)]))] == [FAIL]  # worse: at once
    back = w.update(13.0, good)
    assert [lv for lv, _ in back] == [PASS] and "back in band" in back[0][1] and w.out_of_band == {}


def _stats(loss: float, rtt: float = 0.005, sp: float = 33.0, streaming: float = 10.0) -> LinkStats:
    return LinkStats(loss, 500, rtt, rtt, sp, sp * (1 - loss), streaming)


def test_link_watch_judges_only_what_means_something() -> None:
    w = LinkWatch(mocap_hz=100.0, staleness_s=0.3, control_hz=33.0, timing_valid=True)
    kv, text, lines = w.update(1.0, _stats(0.0, streaming=1.0))
    assert text == "" and lines == [] and kv["link_health"] == "OK"
    assert kv["mocap_rate_hz"] == "nan" and kv["setpoint_rx_hz"] == "nan"  # no whole window yet
    kv, text, lines = w.update(2.0, _stats(0.1))
    assert text.startswith("WARN packet_loss 10.0 %") and kv["packet_loss_pct"] == "10.000"
    assert [lv for lv, _ in lines] == [WARN]
    assert out_of_band_key(kv["link_health"]) == ("WARN packet_loss",)
    sim = LinkWatch(100.0, 0.3, 33.0, timing_valid=False)  # simulated time: no ages nor round trips
    kv, _, _ = sim.update(2.0, _stats(0.0, rtt=0.2))
    assert kv["round_trip_ms"] == "nan" and kv["mocap_age_ms"] == "nan" and kv["link_health"] == "OK"
    kv, text, _ = w.update(3.0, _stats(0.0, rtt=0.3, sp=10.0))
    assert "FAIL round_trip 300.0 ms" in text and "WARN setpoint_rate" in text
    assert w.update(4.0, None)[0]["packet_loss_pct"] == "nan"  # a link without statistics (tests' fakes)


def test_out_of_band_key() -> None:
    assert out_of_band_key("OK") == () and out_of_band_key("") == ()
    assert out_of_band_key("WARN packet_loss 10.2 % (wanted <= 2 %); FAIL round_trip 300.0 ms (wanted <= 50 ms)") == (
        "WARN packet_loss", "FAIL round_trip")
