"""The law of the paper's published simulation figures (control/as_published.py, ``simulate --law as_published``).

Each difference from the corrected law is pinned on its own (the damping, the feed-forward sign, the coded jerk, the
MATLAB's start), and the whole: the published S2 ends at centimetres where the corrected law ends at micrometres.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpe_quadrotor_ros.analysis import simulate as simulate_cli
from bpe_quadrotor_ros.control import as_published, law
from bpe_quadrotor_ros.control.params import CollisionParams, Limits
from bpe_quadrotor_ros.control.trajectory import paper_s1, paper_s2
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim.simulator import FormationController, SimAgent, SimOptions, simulate

pytestmark = pytest.mark.unit


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(3)


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


# ------------------------------------------------------------------------------------------------------------------
# The MATLAB's start
# ------------------------------------------------------------------------------------------------------------------
def test_matlab_rand_is_matlabs_default_stream() -> None:
    # MATLAB after rng('default'): rand(1, 6) = 0.8147 0.9058 0.1270 0.9134 0.6324 0.0975 (its documentation's values)
    assert as_published.matlab_rand(6) == pytest.approx([0.8147237, 0.9057919, 0.1269868, 0.9133759, 0.6323592,
                                                         0.0975404], abs=1e-7)
    state = np.random.RandomState(as_published.MATLAB_DEFAULT_SEED)
    first = as_published.matlab_rand(3, state)
    assert np.array_equal(np.concatenate([first, as_published.matlab_rand(3, state)]), as_published.matlab_rand(6))


@pytest.mark.parametrize("scenario,make", [("paper_s1", paper_s1), ("paper_s2", paper_s2)])
def test_initial_conditions_follow_the_scripts(scenario: str, make: Any) -> None:
    run = as_published.RUNS[scenario]
    p_star0, v_star0 = make().sample(0.0)[:2]
    p0, v0 = as_published.initial_conditions(run, p_star0)
    u = as_published.matlab_rand(24)
    spread = run.position_spread * (u[:12].reshape(4, 3) - 0.5)  # rand(3, 1, 4), column-major: agent-major rows
    want_p = (p_star0 + spread) if run.about_desired else spread
    assert np.array_equal(p0[0], p_star0[0]) and np.array_equal(v0[0], v_star0[0])  # the leader on its trajectory
    assert p0[1:, [0, 2]] == pytest.approx(want_p[1:, [0, 2]], abs=1e-15)
    assert np.all(p0[1:, 1] == 0.0) and np.all(v0[:, 1] == run.speed)
    assert v0[1:, [0, 2]] == pytest.approx(2.0 * (u[12:].reshape(4, 3) - 0.5)[1:, [0, 2]], abs=1e-15)
    # S1 starts within 1 m of each slot per axis; S2 anywhere in a 3 m cube round the origin (its slots are 3 m out)
    bound = 1.0 if scenario == "paper_s1" else 1.5
    assert np.abs(p0[1:] - (p_star0[1:] if run.about_desired else 0.0)).max() <= bound


def test_only_the_two_simulations_have_a_published_run() -> None:
    assert as_published.RUNS["paper_s1"].neighbours[4] == (1, 3)  # erratum E5: the text says {2, 3}
    assert as_published.RUNS["paper_s2"].neighbours == {2: (1,), 3: (2,), 4: (3,)}
    with pytest.raises(InputError, match="paper_s1 and paper_s2"):
        as_published.published_run("paper_flight")


# ------------------------------------------------------------------------------------------------------------------
# The law's primitives against the corrected ones
# ------------------------------------------------------------------------------------------------------------------
def test_feed_forward_has_the_printed_sign(rng: np.random.Generator) -> None:
    """Without the jerk both laws command the same rates (yaw hold off); the feed-forward is the corrected one
    negated (erratum E4)."""
    n = 5
    R = _rotations(rng, n)
    r3 = rng.normal(size=(n, 3))
    r3 /= np.linalg.norm(r3, axis=1, keepdims=True)
    T, j = rng.uniform(2.0, 8.0, n), rng.normal(size=(n, 3))
    m, gain, zero = np.full(n, 0.42), np.full(n, 20.0), np.zeros(n)

    def corrected(jerk: np.ndarray) -> np.ndarray:
        return law.body_rates_batched(R, r3, T, jerk, m, gain, zero, zero)

    def printed(jerk: np.ndarray) -> np.ndarray:
        return as_published.body_rates(R, r3, T, jerk, m, gain)

    assert printed(np.zeros((n, 3))) == pytest.approx(corrected(np.zeros((n, 3))), abs=1e-12)
    ff = corrected(j) - corrected(np.zeros((n, 3)))
    assert np.abs(ff).max() > 0.1
    assert printed(j) - printed(np.zeros((n, 3))) == pytest.approx(-ff, abs=1e-12)


def test_damping_is_absolute_not_relative(rng: np.random.Generator) -> None:
    """``-k_d (v_i - v_i*)`` once per agent: for a follower behind a leader on its trajectory it equals the corrected
    ``+k_d vt_ij``; behind a leader off its velocity it does not see the leader's error at all."""
    g = rng.normal(size=(1, 3))
    g /= np.linalg.norm(g)
    p_ij_star, kp, kd = rng.normal(size=(1, 3)), np.array([1.9]), np.array([3.0])
    v_star = rng.normal(size=(2, 3))
    v = v_star + np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]])  # the leader (row 0) exact, the follower off
    vt_ij = (v[0] - v[1]) - (v_star[0] - v_star[1])
    corrected = law.bearing_terms_batched(g, p_ij_star, vt_ij[None], kp, kd)[0]
    published = as_published.bearing_terms(g, p_ij_star, kp)[0] + as_published.damping(v, v_star, kd[[0, 0]])[1]
    assert published == pytest.approx(corrected, abs=1e-12)
    v[0] += (1.0, 0.0, 0.0)  # the leader off its velocity: the corrected term follows it, the published does not
    vt_ij = (v[0] - v[1]) - (v_star[0] - v_star[1])
    assert law.bearing_terms_batched(g, p_ij_star, vt_ij[None], kp, kd)[0] - corrected == pytest.approx([3.0, 0, 0])
    assert as_published.damping(v, v_star, kd[[0, 0]])[1] == pytest.approx(-3.0 * np.array([0.3, -0.2, 0.1]))


def test_coded_jerk_copies_the_x_row_into_z() -> None:
    traj = paper_s2()
    coded = as_published.CodedJerk(traj)
    t = np.linspace(0.0, 80.0, 33)
    p, v, a, j = traj.sample_many(t)
    cp, cv, ca, cj = coded.sample_many(t)
    assert np.array_equal(cp, p) and np.array_equal(cv, v) and np.array_equal(ca, a)
    assert np.array_equal(cj[..., :2], j[..., :2]) and np.array_equal(cj[..., 2], j[..., 0])
    assert np.abs(j[..., 2] - j[..., 0]).max() > 0.1  # the true z row is another one
    assert coded.ids == traj.ids and coded.breakpoints == traj.breakpoints


def test_unknown_law_is_refused() -> None:
    agents = [SimAgent(1, "leader", (), as_published.GAINS, 0.42), SimAgent(2, "follower", (1,), as_published.GAINS,
                                                                             0.42)]
    with pytest.raises(InputError, match="law: one of corrected, as_published"):
        FormationController(agents, CollisionParams(), Limits(), law="printed")


def test_a_follower_converges_under_the_published_law_without_a_feed_forward_to_spoil_it() -> None:
    """S1's follower 3 tracks a constant desired offset (zero jerk): there the feed-forward sign cannot matter, and
    the published law (absolute damping) converges like the corrected one."""
    traj = paper_s1()
    agents = [SimAgent(a, "leader" if a == 1 else "follower", nb, as_published.GAINS, 0.42)
              for a, nb in ((1, ()), (2, (1,)), (3, (2,)), (4, (1, 3)))]
    opts = SimOptions(duration=60.0, dt=0.05, position_offset=0.5, velocity_offset=0.2, law="as_published")
    res = simulate(agents, traj, CollisionParams(), Limits(), opts)
    e = res.position_error
    assert e[0, 2] > 0.2 and e[-1, 2] < 0.5 * e[0, 2]
    assert np.all(np.isfinite(e)) and e[:, 0].max() < 1e-9  # the leader stays on its trajectory


# ------------------------------------------------------------------------------------------------------------------
# The command: the published figures beside the corrected law
# ------------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def s2_published(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("s2_published")
    assert simulate_cli.main(["paper_s2", "--law", "as_published", "--out", str(out), "--quiet"]) == 0
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    summary["_out"] = str(out)
    return summary


def test_published_s2_ends_at_centimetres_and_the_corrected_at_micrometres(s2_published: dict[str, Any]) -> None:
    s = s2_published
    assert s["law"] == "as_published" and s["duration_s"] == pytest.approx(80.0)
    for k, f in s["followers"].items():
        assert 0.01 <= f["final_position_error_m"] <= 0.10, k  # the published run: 2.0-4.5 cm
        assert s["as_published"]["corrected_same_start"][k]["final_position_error_m"] <= 1e-4, k
    assert s["as_published"]["jerk_z_from_x"] is True
    assert s["followers"]["4"]["neighbours"] == [3]
    p0 = np.array(s["as_published"]["initial_position_m"])
    assert p0[0] == pytest.approx([0.0, 0.0, 0.0]) and np.all(p0[1:, 1] == 0.0)


def test_published_s2_draws_both_laws(s2_published: dict[str, Any]) -> None:
    from PIL import Image

    out = Path(s2_published["_out"])
    for name in ("laws.png", "position_error.png", "velocity_error.png", "paths_3d.png"):
        assert (out / name).stat().st_size > 1000, name
    with Image.open(out / "laws.png") as im:  # two columns (published, corrected) of three rows
        w, h = im.size
        assert w > h


def test_published_s1_flies_the_matlab_graph(tmp_path: Path) -> None:
    assert simulate_cli.main(["paper_s1", "--law", "as_published", "--out", str(tmp_path), "--quiet", "--no-plots",
                              "--duration", "5"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["followers"]["4"]["neighbours"] == [1, 3] and s["as_published"]["jerk_z_from_x"] is False
    assert not (tmp_path / "laws.png").exists()


@pytest.mark.parametrize("extra,message", [
    ([], "paper_s1 and paper_s2 only"),
    (["--seed", "3"], "--seed does not apply"),
    (["--like-mock"], "--like-mock does not apply"),
])
def test_published_law_refuses_what_it_cannot_fly(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 extra: list[str], message: str) -> None:
    config = "paper_flight" if not extra else "paper_s2"
    rc = simulate_cli.main([config, "--law", "as_published", "--out", str(tmp_path), "--quiet", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0]
    assert not (tmp_path / "summary.json").exists()


def test_the_corrected_law_is_the_default_and_unchanged(tmp_path: Path) -> None:
    assert simulate_cli.main(["paper_s2", "--out", str(tmp_path), "--quiet", "--no-plots"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["law"] == "corrected" and "as_published" not in s
    # today's S2 result (README, offline simulation): 2.2e-6, 3.0e-6, 6.2e-6 m at 80 s
    finals = [s["followers"][k]["final_position_error_m"] for k in ("2", "3", "4")]
    assert finals == pytest.approx([2.19e-6, 2.96e-6, 6.16e-6], rel=0.02)


_PRINTED_RATES = as_published.body_rates  # the module's own, before any test swaps it


def _published_s2(monkeypatch: pytest.MonkeyPatch, feed_forward_sign: float, coded_jerk: bool) -> np.ndarray:
    """Final follower errors [m] of the published S2 with the feed-forward's sign set (+1 printed, -1 corrected) and
    the MATLAB's coded jerk or the true one."""
    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config

    printed = _PRINTED_RATES

    def rates(R: np.ndarray, r3: np.ndarray, T: np.ndarray, j: np.ndarray, m: np.ndarray, n: np.ndarray) -> np.ndarray:
        base = printed(R, r3, T, np.zeros_like(j), m, n)
        return base + feed_forward_sign * (printed(R, r3, T, j, m, n) - base)

    monkeypatch.setattr(as_published, "body_rates", rates)
    cfg = load_config(resolve_config("paper_s2"))
    pub, _ = simulate_cli.published_setups(cfg, SimOptions(duration=80.0, dt=0.1))
    traj = pub.trajectory if coded_jerk else cfg.trajectory
    res = simulate(pub.agents, traj, cfg.collision, cfg.limits, pub.options)
    out: np.ndarray = res.position_error[-1, 1:]
    return out


def test_the_printed_feed_forward_sign_is_what_keeps_s2_at_centimetres(monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/control.md#as-published: with the feed-forward's sign corrected (E4) and the true jerk, the published law
    (absolute damping, the MATLAB's start) ends at micrometres too; the coded jerk alone leaves millimetres."""
    assert np.all(_published_s2(monkeypatch, -1.0, coded_jerk=False) <= 1e-4)
    coded = _published_s2(monkeypatch, -1.0, coded_jerk=True)
    assert np.all((coded >= 5e-4) & (coded <= 5e-3))  # 1.2, 1.7, 2.5 mm
    assert np.all(_published_s2(monkeypatch, +1.0, coded_jerk=False) >= 0.01)  # the sign alone: centimetres
