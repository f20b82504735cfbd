"""Link health: motion-capture rate and age, MAVLink packet loss, round-trip time and setpoint rate (pure).

The statistics are small objects fed with the time passed in (no clock, no I/O): :class:`SequenceLoss` counts
MAVLink sequence gaps, :class:`RoundTrip` pairs TIMESYNC requests with PX4's answers, :class:`EventRate` counts
events per second, :class:`LinkHealth` bundles the three for one vehicle link (``mavlink/link.py`` feeds it), and
:class:`MocapMeter` follows one vehicle's motion capture (the controller node feeds it at its tick).

The bands (:class:`Band`) say which values are fine, worth a warning or a failure. ``preflight`` judges its
observations with the same bands as the controllers judge the live values, so a link that passed preflight and
degrades in flight is reported against the same numbers. Windows are :data:`WINDOW_S` long: a few seconds, as
crazyswarm2 and PX4's own ``mavlink status`` average.

Units: times [s], rates [Hz], loss a fraction in [0, 1]; :class:`Band` scales them for display (ms, %).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
LEVELS = (PASS, WARN, FAIL)
WINDOW_S = 5.0  # [s] statistics cover the last few seconds
BUCKET_S = 0.25  # [s] time resolution of the windows
MIN_FRAMES = 20  # frames a window needs before its packet loss is judged
ROUND_TRIP_TIMEOUT_S = 2.0  # [s] a TIMESYNC request unanswered this long is forgotten
MAX_PENDING_REQUESTS = 16  # TIMESYNC requests remembered at once (a flood of answers cannot grow the table)
SEQ_WRAP = 256  # MAVLink's sequence number is one byte
STREAM_GAP_S = 0.5  # [s] a pause this long between setpoints starts a new stream (the rate is judged per stream)

# Band limits, shared by preflight and the live diagnostics (docs/hardware.md, "Link health").
MOCAP_RATE_WARN = (0.8, 1.2)  # fraction of rates.mocap_hz: crazyswarm2 warns outside 80-120 Hz for 100 Hz
MOCAP_RATE_FAIL_LOW = 0.25  # fraction of rates.mocap_hz: below it the controllers see stale data between samples
MOCAP_AGE_WARN_S = 0.02  # [s] newest sample older than this at reception: a slow bridge or unsynchronised clocks
PACKET_LOSS_WARN = 0.02  # fraction of MAVLink frames missing: a good WiFi or radio link loses well under 1 %
PACKET_LOSS_FAIL = 0.2
ROUND_TRIP_WARN_S = 0.05  # [s] TIMESYNC round trip: local WiFi or a radio is a few ms to tens of ms
ROUND_TRIP_FAIL_S = 0.25  # [s] a setpoint this late is flown a quarter second after the law computed it
SETPOINT_RATE_WARN = 0.8  # fraction of rates.control_hz reaching PX4
SETPOINT_RATE_FAIL_HZ = 2.0  # [Hz] PX4 leaves OFFBOARD below 2 Hz


@dataclass(frozen=True)
class Band:
    """Where the values of one quantity are fine.

    A value outside ``[warn_low, warn_high]`` is WARN, outside ``[fail_low, fail_high]`` FAIL; NaN is not judged.

    Attributes:
        name: the quantity (``packet_loss``, ...).
        unit: display unit (``%``, ``ms``, ``Hz``).
        scale: display value = value * scale (a fraction as %, seconds as ms).
        warn_low, warn_high, fail_low, fail_high: limits in the quantity's own unit (fraction, s, Hz).
        why: why it matters (one sentence).
    """

    name: str
    unit: str
    scale: float = 1.0
    warn_low: float = -math.inf
    warn_high: float = math.inf
    fail_low: float = -math.inf
    fail_high: float = math.inf
    why: str = ""

    def level(self, value: float) -> str | None:
        """PASS, WARN or FAIL for ``value``; None for NaN (not measured)."""
        if not math.isfinite(value) and not math.isinf(value):
            return None
        if value < self.fail_low or value > self.fail_high:
            return FAIL
        if value < self.warn_low or value > self.warn_high:
            return WARN
        return PASS

    def show(self, value: float) -> str:
        """``value`` in display units, e.g. ``10.2 %``; ``n/a`` for NaN."""
        if not math.isfinite(value):
            return "n/a" if math.isnan(value) else ("inf " + self.unit)
        v = value * self.scale
        return f"{v:.1f} {self.unit}" if abs(v) < 1000 else f"{v:.0f} {self.unit}"

    def wanted(self) -> str:
        """The PASS range in display units, e.g. ``<= 2 %`` or ``80 .. 120 Hz``."""
        lo, hi = self.warn_low * self.scale, self.warn_high * self.scale
        if math.isinf(lo) and math.isinf(hi):
            return "any"
        if math.isinf(lo):
            return f"<= {hi:g} {self.unit}"
        if math.isinf(hi):
            return f">= {lo:g} {self.unit}"
        return f"{lo:g} .. {hi:g} {self.unit}"


def mocap_rate_band(mocap_hz: float) -> Band:
    """Motion-capture rate band for the experiment's ``rates.mocap_hz`` [Hz]."""
    return Band("mocap_rate", "Hz", 1.0, MOCAP_RATE_WARN[0] * mocap_hz, MOCAP_RATE_WARN[1] * mocap_hz,
                MOCAP_RATE_FAIL_LOW * mocap_hz, math.inf,
                "the law and PX4's estimator assume this rate; a bridge at half rate doubles the data's age")


def mocap_age_band(staleness_s: float) -> Band:
    """Age of the newest motion-capture sample at reception [s]; FAIL at the experiment's ``safety.staleness_s``."""
    return Band("mocap_age", "ms", 1e3, -math.inf, MOCAP_AGE_WARN_S, -math.inf, staleness_s,
                "the law acts on where the vehicle was this long ago; at staleness_s the mission stops")


PACKET_LOSS_BAND = Band("packet_loss", "%", 100.0, -math.inf, PACKET_LOSS_WARN, -math.inf, PACKET_LOSS_FAIL,
                        "lost setpoints and commands: a link that drops this many drops the offboard stream too")
ROUND_TRIP_BAND = Band("round_trip", "ms", 1e3, -math.inf, ROUND_TRIP_WARN_S, -math.inf, ROUND_TRIP_FAIL_S,
                       "every setpoint reaches PX4 about half of this after the law computed it")


def setpoint_rate_band(control_hz: float) -> Band:
    """Band of the setpoint rate reaching PX4 for the experiment's ``rates.control_hz`` [Hz]."""
    return Band("setpoint_rate", "Hz", 1.0, SETPOINT_RATE_WARN * control_hz, math.inf, SETPOINT_RATE_FAIL_HZ,
                math.inf, "the law's bandwidth assumes its rate; PX4 leaves OFFBOARD below 2 Hz")


# ------------------------------------------------------------------------------------------------ statistics


class _Buckets:
    """Two counters per :data:`BUCKET_S` slot over the last ``window_s`` (O(1) per event, bounded memory)."""

    __slots__ = ("_q", "_window", "_n")

    def __init__(self, window_s: float) -> None:
        self._window = float(window_s)
        self._n = max(1, round(window_s / BUCKET_S))
        self._q: deque[list[float]] = deque()

    def add(self, t: float, a: float, b: float = 0.0) -> None:
        slot = math.floor(t / BUCKET_S)
        q = self._q
        if q and q[-1][0] == slot:
            q[-1][1] += a
            q[-1][2] += b
        else:
            q.append([slot, a, b])
            if len(q) > self._n + 1:
                q.popleft()

    def totals(self, now: float) -> tuple[float, float]:
        """Sums of both counters over the slots inside the window ending at ``now``."""
        first = math.floor(now / BUCKET_S) - self._n + 1
        q = self._q
        while q and q[0][0] < first:
            q.popleft()
        return sum(e[1] for e in q), sum(e[2] for e in q)


class EventRate:
    """Events per second over the last ``window_s``, from ``add(t)`` calls.

    The rate is taken over the time since the first event when that is shorter than the window (the first seconds
    of a stream are not diluted by the time before it).
    """

    __slots__ = ("_b", "_window", "t_first", "t_last", "total")

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self._b = _Buckets(window_s)
        self._window = float(window_s)
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.total = 0

    def add(self, t: float, n: int = 1) -> None:
        """``n`` events at time ``t`` [s]."""
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        self.total += n
        self._b.add(t, n)

    def rate(self, now: float) -> float:
        """Events per second [Hz] at ``now`` [s]; NaN before the first event."""
        if self.t_first is None:
            return math.nan
        span = min(self._window, now - self.t_first)
        if span <= 0.0:
            return math.nan
        n, _ = self._b.totals(now)
        return n / span

    def covers_window(self, now: float) -> bool:
        """True once events have been counted for a whole window."""
        return self.t_first is not None and now - self.t_first >= self._window


class SequenceLoss:
    """MAVLink packet loss from one sender's sequence numbers (one byte, wrapping at 256).

    A jump forward by ``d`` counts ``d - 1`` frames missing; a repeated number is a duplicate and an older one a
    late frame (reordering): both are ignored, except that a late frame takes back one missing frame. So a link that
    reorders without losing shows no loss. A jump of more than half the sequence space is read as a late frame too.
    """

    __slots__ = ("_b", "_last", "received", "missing")

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self._b = _Buckets(window_s)
        self._last: int | None = None
        self.received = 0
        self.missing = 0

    def frame(self, seq: int, t: float) -> None:
        """A frame with sequence number ``seq`` arrived at ``t`` [s]."""
        seq = int(seq) % SEQ_WRAP
        last = self._last
        self.received += 1
        if last is None:
            self._last = seq
            self._b.add(t, 1.0, 0.0)
            return
        d = (seq - last) % SEQ_WRAP
        if d == 0:
            return  # duplicate
        if d > SEQ_WRAP // 2:
            if self.missing > 0:  # late: it was counted missing when the later frame came
                self.missing -= 1
                self._b.add(t, 1.0, -1.0)
            return
        self._last = seq
        self.missing += d - 1
        self._b.add(t, 1.0, float(d - 1))

    def loss(self, now: float) -> tuple[float, int]:
        """(missing / (received + missing) over the window ending at ``now``, frames seen in it); the fraction is
        NaN with fewer than :data:`MIN_FRAMES` frames."""
        got, lost = self._b.totals(now)
        lost = max(lost, 0.0)
        if got < MIN_FRAMES:
            return math.nan, int(got)
        return lost / (got + lost), int(got)


class RoundTrip:
    """Round-trip times from TIMESYNC: a request carries our time in ``ts1``; PX4 answers with ``tc1`` its own time
    (nonzero) and ``ts1`` echoed (``mavlink_timesync.cpp``). Only answers to our own pending requests count: PX4
    also sends requests of its own (``tc1 == 0``), and another program's answer never matches one of ours."""

    __slots__ = ("_pending", "_samples", "_window", "requests", "answers")

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self._pending: dict[int, float] = {}
        self._samples: deque[tuple[float, float]] = deque()
        self._window = float(window_s)
        self.requests = 0
        self.answers = 0

    def request(self, t: float) -> int:
        """Register a request sent at ``t`` [s]; returns the ``ts1`` to send (ns of ``t``, made unique)."""
        ts1 = max(1, round(t * 1e9))
        while ts1 in self._pending:
            ts1 += 1
        self._pending[ts1] = t
        for key in [k for k, t0 in self._pending.items() if t - t0 > ROUND_TRIP_TIMEOUT_S]:
            del self._pending[key]
        while len(self._pending) > MAX_PENDING_REQUESTS:
            del self._pending[next(iter(self._pending))]
        self.requests += 1
        return ts1

    def cancel(self, ts1: int) -> None:
        """Forget a request that could not be sent."""
        if self._pending.pop(int(ts1), None) is not None:
            self.requests -= 1

    def answer(self, tc1: int, ts1: int, t: float) -> float | None:
        """An incoming TIMESYNC at ``t`` [s]; its round trip [s] if it answers one of our requests, else None."""
        if int(tc1) == 0:
            return None  # a request, not an answer
        t0 = self._pending.pop(int(ts1), None)
        if t0 is None or t < t0:
            return None
        rtt = t - t0
        self._samples.append((t, rtt))
        self.answers += 1
        return rtt

    def samples(self) -> tuple[float, ...]:
        """The round trips [s] kept (those of the last window, as of the last :meth:`stats`)."""
        return tuple(r for _, r in self._samples)

    def stats(self, now: float) -> tuple[float, float, int]:
        """(median, max, count) of the round trips [s] in the window ending at ``now``; NaN without samples."""
        q = self._samples
        while q and now - q[0][0] > self._window:
            q.popleft()
        values = sorted(r for _, r in q)
        if not values:
            return math.nan, math.nan, 0
        return values[len(values) // 2], values[-1], len(values)


@dataclass(frozen=True)
class LinkStats:
    """One vehicle link's health over the last window.

    Attributes:
        packet_loss: fraction of the vehicle's frames missing (sequence gaps), NaN with too few frames.
        frames: vehicle frames received in the window.
        round_trip_s: median TIMESYNC round trip [s], NaN without answers.
        round_trip_max_s: the largest one [s].
        setpoint_hz: setpoints sent per second [Hz], NaN before the first.
        setpoint_rx_hz: setpoints reaching PX4 per second [Hz], estimated as ``setpoint_hz * (1 - packet_loss)``
            (the loss seen from the vehicle stands for the loss towards it; PX4 does not report what it received).
        streaming_s: how long setpoints have flowed without a pause of :data:`STREAM_GAP_S` [s]; 0 when not.
    """

    packet_loss: float
    frames: int
    round_trip_s: float
    round_trip_max_s: float
    setpoint_hz: float
    setpoint_rx_hz: float
    streaming_s: float


class LinkHealth:
    """Packet loss, round trip and setpoint rate of one vehicle link; fed by the link, read by the node."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = float(window_s)
        self.loss = SequenceLoss(window_s)
        self.round_trip = RoundTrip(window_s)
        self.setpoints = EventRate(window_s)
        self._stream_start: float | None = None

    def on_frame(self, seq: int, t: float) -> None:
        """A frame of the vehicle (its system and autopilot component) with sequence number ``seq`` at ``t``."""
        self.loss.frame(seq, t)

    def on_setpoint(self, t: float) -> None:
        """A setpoint left at ``t`` [s]."""
        last = self.setpoints.t_last
        if last is None or t - last > STREAM_GAP_S or self._stream_start is None:
            self._stream_start = t
        self.setpoints.add(t)

    def stats(self, now: float) -> LinkStats:
        """The statistics at ``now`` [s]."""
        loss, frames = self.loss.loss(now)
        rtt, rtt_max, _ = self.round_trip.stats(now)
        last = self.setpoints.t_last
        streaming = last is not None and now - last <= STREAM_GAP_S and self._stream_start is not None
        sp = self.setpoints.rate(now) if streaming else math.nan
        rx = sp * (1.0 - loss) if math.isfinite(loss) else sp
        span = now - self._stream_start if streaming and self._stream_start is not None else 0.0
        return LinkStats(loss, frames, rtt, rtt_max, sp, rx, span)


class MocapMeter:
    """One vehicle's motion capture as its controller sees it: samples per second and their age at reception.

    Args:
        window_s: rate window [s].
    """

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.rate = EventRate(window_s)
        self._count: int | None = None
        self._ages: list[float] = []  # reception time minus stamp of the newest sample at each update [s]

    def update(self, now: float, count: int, age_s: float) -> None:
        """At ``now`` [s] the subscription has taken ``count`` samples in all, the newest ``age_s`` old [s] at
        reception (NaN: unknown, e.g. on simulated time)."""
        if self._count is None:
            self._count = count
            if count:
                self.rate.add(now, count)
        elif count > self._count:
            self.rate.add(now, count - self._count)
            self._count = count
            if math.isfinite(age_s) and len(self._ages) < 10_000:
                self._ages.append(age_s)

    def take_ages(self) -> tuple[float, float]:
        """(median, max) age [s] of the samples since the previous call (NaN if none); starts a new period."""
        ages, self._ages = sorted(self._ages), []
        if not ages:
            return math.nan, math.nan
        return ages[len(ages) // 2], ages[-1]


# ------------------------------------------------------------------------------------------------ judging


@dataclass(frozen=True)
class Judgement:
    """One quantity against its band.

    Attributes:
        band: the band.
        value: the value (band units before scaling).
        level: PASS, WARN or FAIL.
    """

    band: Band
    value: float
    level: str

    def text(self) -> str:
        """``packet_loss 10.2 % (wanted <= 2 %)``."""
        return f"{self.band.name} {self.band.show(self.value)} (wanted {self.band.wanted()})"


def judge(values: Iterable[tuple[Band, float]]) -> list[Judgement]:
    """The judgements of the measured values (NaN values are left out)."""
    out = []
    for band, value in values:
        level = band.level(value)
        if level is not None:
            out.append(Judgement(band, value, level))
    return out


def worst(levels: Iterable[str]) -> str:
    """The worst of PASS/WARN/FAIL levels (PASS for none)."""
    rank = {PASS: 0, WARN: 1, FAIL: 2}
    return max(levels, key=lambda lv: rank[lv], default=PASS)


class BandWatch:
    """Turns successive judgements into console lines: one when a quantity leaves its band, one when it comes back,
    and a reminder every ``repeat_s`` while it stays out (a flight log must not drown in repeats).

    Args:
        repeat_s: reminder period [s].
    """

    def __init__(self, repeat_s: float = 10.0) -> None:
        self.repeat_s = float(repeat_s)
        self._out: dict[str, tuple[str, float]] = {}  # band name -> (level, time of the last line)

    def update(self, now: float, judgements: Iterable[Judgement]) -> list[tuple[str, str]]:
        """(level, line) pairs to log at ``now`` [s]: WARN/FAIL lines for values out of band, PASS lines for values
        back in it."""
        lines: list[tuple[str, str]] = []
        seen = set()
        for j in judgements:
            seen.add(j.band.name)
            prev = self._out.get(j.band.name)
            if j.level == PASS:
                if prev is not None:
                    del self._out[j.band.name]
                    lines.append((PASS, f"link health: {j.text()}: back in band"))
                continue
            if prev is None or prev[0] != j.level or now - prev[1] >= self.repeat_s:
                self._out[j.band.name] = (j.level, now)
                lines.append((j.level, f"link health {j.level}: {j.text()}: {j.band.why}"))
        return lines

    @property
    def out_of_band(self) -> Mapping[str, str]:
        """Band name -> level of the quantities out of band now."""
        return {k: v[0] for k, v in self._out.items()}


# Keys of the link-health values on /diagnostics (strings, "nan" when not judged); flight/report.py reads them.
DIAGNOSTIC_KEYS = {
    "mocap_rate": "mocap_rate_hz", "mocap_age": "mocap_age_ms", "packet_loss": "packet_loss_pct",
    "round_trip": "round_trip_ms", "setpoint_rate": "setpoint_rx_hz",
}
LINK_HEALTH_KEY = "link_health"  # "OK", or the out-of-band judgements joined by "; "


class LinkWatch:
    """One vehicle's live link health in its controller: the values, their bands, the console lines.

    The controller feeds :attr:`mocap` at every tick and calls :meth:`update` with the link's :class:`LinkStats`
    when it publishes its diagnostics. A value is judged only once it means something: the motion-capture rate after
    a whole window of samples, the packet loss with :data:`MIN_FRAMES` frames, the setpoint rate after a whole window
    of uninterrupted streaming (not before the take-off nor after the landing), ages and round trips only on the
    system clock (``timing_valid``; simulated time dates receptions by the tick).

    Args:
        mocap_hz: the experiment's ``rates.mocap_hz`` [Hz].
        staleness_s: ``safety.staleness_s`` [s].
        control_hz: the controller's rate [Hz].
        timing_valid: ages and round trips are measured on the system clock.
        repeat_s: period of the reminders while a value stays out of its band [s].
    """

    def __init__(self, mocap_hz: float, staleness_s: float, control_hz: float, timing_valid: bool,
                 repeat_s: float = 10.0) -> None:
        self.mocap = MocapMeter()
        self.timing_valid = bool(timing_valid)
        self.bands = {"mocap_rate": mocap_rate_band(mocap_hz), "mocap_age": mocap_age_band(staleness_s),
                      "packet_loss": PACKET_LOSS_BAND, "round_trip": ROUND_TRIP_BAND,
                      "setpoint_rate": setpoint_rate_band(control_hz)}
        self.watch = BandWatch(repeat_s)

    def values(self, now: float, link: LinkStats | None) -> dict[str, float]:
        """The values to judge at ``now`` [s] (NaN where not judged yet); starts a new age period."""
        age, _ = self.mocap.take_ages()
        rate = self.mocap.rate
        out = {"mocap_rate": rate.rate(now) if rate.covers_window(now) else math.nan,
               "mocap_age": age if self.timing_valid else math.nan,
               "packet_loss": math.nan, "round_trip": math.nan, "setpoint_rate": math.nan}
        if link is not None:
            out["packet_loss"] = link.packet_loss
            out["round_trip"] = link.round_trip_s if self.timing_valid else math.nan
            out["setpoint_rate"] = link.setpoint_rx_hz if link.streaming_s >= WINDOW_S else math.nan
        return out

    def update(self, now: float, link: LinkStats | None) -> tuple[dict[str, str], str, list[tuple[str, str]]]:
        """Judge at ``now`` [s]: (diagnostic key/values, the out-of-band judgements as one text ('' if none),
        (level, line) pairs for the console)."""
        values = self.values(now, link)
        judged = judge((self.bands[name], v) for name, v in values.items())
        kv = {DIAGNOSTIC_KEYS[name]: ("nan" if not math.isfinite(v) else f"{v * self.bands[name].scale:.3f}")
              for name, v in values.items()}
        bad = [j for j in judged if j.level != PASS]
        text = "; ".join(f"{j.level} {j.text()}" for j in bad)
        kv[LINK_HEALTH_KEY] = text or "OK"
        return kv, text, self.watch.update(now, judged)


# Which end of each diagnostic value is the bad one (the report keeps the worst value of a flight).
WORST_IS_LOW = frozenset({"mocap_rate_hz", "setpoint_rx_hz"})


def out_of_band_key(text: str) -> tuple[str, ...]:
    """The levels and names of a ``link_health`` text (``"WARN packet_loss 10.2 % (...); ..."`` ->
    ``("WARN packet_loss",)``): what changes when a value leaves or re-enters its band, not when it moves inside."""
    if not text or text == "OK":
        return ()
    return tuple(" ".join(part.split()[:2]) for part in text.split("; ") if part.strip())
