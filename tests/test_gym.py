"""Gymnasium wrapper and the built-in navigation env."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import c3bf  # noqa: E402
from c3bf.batch import BatchSafetyFilter  # noqa: E402
from c3bf.gym import C3BFNavEnv, SafetyFilterVectorWrapper, SafetyFilterWrapper, nav_obstacles, nav_state  # noqa: E402


def _wrapped(**kw):
    env = C3BFNavEnv(**kw)
    filt = c3bf.SafetyFilter(env.model, "c3bf")
    return SafetyFilterWrapper(env, filt, nav_state, nav_obstacles)


def test_env_passes_checker():
    check_env(C3BFNavEnv(), skip_render_check=True)
    check_env(_wrapped(), skip_render_check=True)


def _rollout(env, seed, steps=150):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    infos = []
    for _ in range(steps):
        x, g = env.unwrapped.state, env.unwrapped.goal
        # naive agent: full throttle toward the goal, ignores obstacles
        psi = np.arctan2(g[1] - x[1], g[0] - x[0]) - x[2]
        act = np.array([1.0, 6.0 * np.sin(psi) - 2 * x[4]], dtype=np.float32)
        obs, r, term, trunc, info = env.step(np.clip(act, env.action_space.low, env.action_space.high))
        out.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), infos


def test_interventions_reported_and_safe():
    env = _wrapped(n_obstacles=4, obstacle_speed=0.05)
    free = C3BFNavEnv(n_obstacles=4, obstacle_speed=0.05)
    n_mod, collisions_safe, collisions_free = 0, 0, 0
    for seed in range(8):
        _, infos = _rollout(env, seed)
        for info in infos:
            sf = info["safety_filter"]
            assert set(sf) == {"u_ref", "u", "modified", "status", "min_h"}
            assert sf["modified"] == bool(np.any(sf["u"] != sf["u_ref"]))
            assert np.all(sf["u"] >= env.unwrapped.model.u_min - 1e-9) and np.all(sf["u"] <= env.unwrapped.model.u_max + 1e-9)
            n_mod += sf["modified"]
        collisions_safe += any(i["collided"] for i in infos)
        _, infos_free = _rollout(free, seed)
        collisions_free += any(i["collided"] for i in infos_free)
    assert n_mod > 0 and env.interventions >= 0
    assert collisions_free > 0  # the naive agent does hit things
    assert collisions_safe < collisions_free


def test_seeded_reproducibility():
    a, _ = _rollout(_wrapped(), seed=3)
    b, _ = _rollout(_wrapped(), seed=3)
    c, _ = _rollout(_wrapped(), seed=4)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


@pytest.mark.parametrize("batched", [True, False])
def test_vector_wrapper(batched):
    B = 4
    venv = gymnasium.vector.SyncVectorEnv([lambda: C3BFNavEnv(n_obstacles=3) for _ in range(B)])
    model = c3bf.make_model("unicycle")
    filt = BatchSafetyFilter(model, "c3bf") if batched else c3bf.SafetyFilter(model, "c3bf")
    env = SafetyFilterVectorWrapper(venv, filt, nav_state, nav_obstacles)
    env.reset(seed=11)
    single = c3bf.SafetyFilter(model, "c3bf")
    mods = 0
    for _ in range(60):
        subs = [e.unwrapped for e in venv.envs]
        X = [s.state.copy() for s in subs]
        O = [s.obstacles() for s in subs]
        acts = np.tile(np.array([1.0, 0.0], dtype=np.float32), (B, 1))
        _, _, term, trunc, info = env.step(acts)
        sf = info["safety_filter"]
        assert sf["u"].shape == (B, 2) and sf["status"].shape == (B,)
        for i in range(B):  # same as the single filter on each sub-env
            u_i, _ = single(X[i], acts[i].astype(float), O[i])
            np.testing.assert_allclose(sf["u"][i], u_i, atol=1e-9)
        mods += int(sf["modified"].sum())
    assert mods > 0
    venv.close()


def test_wrapper_rejects_non_filter():
    with pytest.raises(c3bf.C3BFInputError):
        SafetyFilterWrapper(C3BFNavEnv(), object(), nav_state, nav_obstacles)


def test_one_ulp_solver_moves_are_not_counted_as_interventions(monkeypatch):
    def run(nudge: bool) -> tuple[int, int]:
        env = _wrapped(n_obstacles=2, obstacle_speed=0.05)  # two obstacles: the QP solver, not the closed form
        solver = env.filter._solver
        real = solver.active_set.solve

        def nudged(u_ref, A, b):  # the solver's answer moved by one ulp when it keeps u_ref (issue 10)
            out = real(u_ref, A, b)
            if out is not None and out[0] == list(u_ref):
                return [float(np.nextafter(a, np.inf)) for a in u_ref], out[1]
            return out

        if nudge:
            monkeypatch.setattr(solver.active_set, "solve", nudged)
        env.reset(seed=1)
        steps = 0
        for _ in range(80):
            _obs, _r, term, trunc, _info = env.step(np.array([0.3, 0.0], dtype=np.float32))
            steps += 1
            if term or trunc:
                break
        return env.interventions, steps

    clean, steps = run(False)
    assert 0 < clean < steps  # the filter does act on some steps, not all
    assert run(True) == (clean, steps)  # main: every nudged step counted as an intervention
