"""shine finetune (shine_lab.finetune): the closed-loop term's gradient steps lower it on fixed
labelled decisions; the decision's recomputed network input gives the step's own class costs;
bad settings are one line."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from shine_jax import checkpoint, network
from shine_lab import finetune as ft


def _features(key, n=24, k=4, m=3, h=8):
    k1, k2, k3 = jax.random.split(key, 3)
    robot = jnp.cumsum(0.5 * jnp.ones((n, h, 2)), 1) + 0.1 * jax.random.normal(k1, (n, h, 2))
    neighbours = 3.0 * jax.random.normal(k2, (n, m, h, 2))
    hs = jax.random.randint(k3, (n, k, m), -1, 2).astype(jnp.float32)
    return jax.jit(jax.vmap(lambda r, nb, hh: network.featurize(
        r, jnp.ones(h, bool), neighbour_positions=nb, neighbour_present=jnp.ones((m, h), bool),
        h=hh, candidate_mask=jnp.ones(k, bool))))(robot, neighbours, hs)


def test_the_closed_loop_term_falls_under_its_gradient_steps():
    params = checkpoint.load_shipped("all")[0]
    net = network.NetworkConfig()
    feats = _features(jax.random.PRNGKey(0))
    valid = np.ones((24, 4), bool)
    valid[:, 3] = False
    target = np.zeros((24, 4), bool)
    target[np.arange(24), np.arange(24) % 3] = True  # one oracle class per decision
    loss = jax.jit(lambda p: ft.closed_loop_loss(p, feats, valid, target, net))
    opt = optax.adam(1e-3)
    state, before = opt.init(params), float(loss(params))
    step = jax.jit(lambda p, s: (lambda g: opt.update(g, s, p))(jax.grad(loss)(p)))
    for _ in range(30):
        updates, state = step(params, state)
        params = optax.apply_updates(params, updates)
    assert float(loss(params)) < 0.8 * before
    # an invalid class never counts: the loss is finite although class 3 has no probability
    assert np.isfinite(before)


def test_the_uniform_loss_is_the_loss_of_equal_costs():
    """uniform_loss is closed_loop_loss with every valid class at the same cost."""
    valid = np.array([[1, 1, 0, 0], [1, 1, 1, 1], [0, 0, 1, 0]], bool)
    target = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0]], bool)
    want = np.mean([np.log(2), np.log(2), 0.0])
    assert ft.uniform_loss(valid, target) == pytest.approx(want)
    logits = np.where(valid, 0.0, -np.inf)
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    got = -np.mean(np.log(np.where(target & valid, np.exp(logp), 0.0).sum(-1)))
    assert got == pytest.approx(want)


def test_the_loss_is_zero_when_every_valid_class_is_a_target():
    params = checkpoint.load_shipped("all")[0]
    feats = _features(jax.random.PRNGKey(1), n=4)
    valid = np.ones((4, 4), bool)
    loss = jax.jit(lambda p: ft.closed_loop_loss(p, feats, valid, valid, network.NetworkConfig()))
    assert float(loss(params)) == pytest.approx(0.0, abs=1e-5)


def test_bad_finetune_settings_are_one_error():
    with pytest.raises(ValueError, match="finetune.rounds"):
        ft.FinetuneConfig(rounds=0)
    with pytest.raises(ValueError, match="learning_rate"):
        ft.FinetuneConfig(learning_rate=0.0)


def _imitation(n=3):
    """A stand-in for imitation_data's (problems dict, candidates dict)."""
    rng = np.random.default_rng(0)
    return ({"robot_history": rng.normal(size=(n, 8, 2)), "neighbour_history":
             rng.normal(size=(n, 4, 8, 2)), "neighbour_present": np.ones((n, 4, 8), bool)},
            {"h": rng.integers(-1, 2, (n, 4, 4)).astype(np.float32),
             "valid": np.ones((n, 4), bool), "labels": rng.random((n, 4)).astype(np.float32)})


def test_the_imitation_file_round_trips_and_refuses_another_runs(tmp_path, shine_fails):
    meta = ft.imitation_meta(3, seed=0, held_out=None)
    path = ft.save_imitation(tmp_path / "imitation.npz", _imitation(), meta=meta)
    got = ft.load_imitation(path, expect=meta)
    for a, b in zip(got, _imitation(), strict=True):
        assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
    assert [p.name for p in tmp_path.iterdir()] == ["imitation.npz"]  # no temporary left
    with pytest.raises(ft.UserError, match="problems 3 where this run asks for 2048"):
        ft.load_imitation(path, expect=ft.imitation_meta(2048, seed=0, held_out=None))
    # through the command, before anything is written: another fold, a missing file, a foreign
    # file, and a run without an imitation term
    assert "held_out None where this run asks for 'eth'" in shine_fails(
        "finetune", "--fold", "eth", "--imitation", str(path),
        "--set", "finetune.imitation_problems=3")
    assert "no such file" in shine_fails("finetune", "--imitation", str(tmp_path / "nope.npz"))
    (tmp_path / "foreign.npz").write_bytes(b"not a zip")
    assert "not an imitation file" in shine_fails("finetune", "--imitation",
                                                  str(tmp_path / "foreign.npz"))
    assert "no imitation term" in shine_fails("finetune", "--imitation", str(path), "--set",
                                              "finetune.imitation_problems=0")


@pytest.mark.parametrize("args, message", [
    (["--set", "finetune.rounds=0"], "finetune.rounds"),
    (["--scenario", "replay"], "built from recordings"),
    (["--episodes", "0"], "--episodes"),
])
def test_shine_finetune_rejects_bad_flags_in_one_line(args, message, shine_fails):
    assert message in shine_fails("finetune", *args)


def test_a_fold_starts_from_its_weights_and_never_imitates_its_scene(tmp_path, monkeypatch):
    """--fold SCENE: the shipped fold's weights, imitation problems from the other scenes, and
    DIR/SCENE.msgpack (a Table I checkpoint directory); the fine-tune itself is stubbed."""
    import json

    import shine_cli
    from shine_train import eth_ucy

    seen = {}
    real_load = checkpoint.load_shipped

    def load_shipped(name, *a, **k):
        seen["weights"] = name
        return real_load(name, *a, **k)

    def imitation_data(n, *, held_out=None, **kw):
        seen["held_out"] = held_out
        seen["train_files"] = {f[0] for f in eth_ucy.leave_one_out(held_out).train}
        return _imitation()

    monkeypatch.setattr(checkpoint, "load_shipped", load_shipped)
    monkeypatch.setattr(ft, "imitation_data", imitation_data)
    monkeypatch.setattr(ft, "finetune", lambda tree, *, params, **kw: (params, {"rounds": []}))
    assert shine_cli.main(["finetune", "--fold", "hotel", "--out", str(tmp_path)]) == 0
    assert seen["weights"] == "hotel" and seen["held_out"] == "hotel"
    assert not seen["train_files"] & set(eth_ucy.SCENES["hotel"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "hotel.finetune.json", "hotel.imitation.npz", "hotel.msgpack"]
    assert json.loads((tmp_path / "hotel.finetune.json").read_text())["fold"] == "hotel"
    meta = checkpoint.load(tmp_path / "hotel.msgpack")[2]
    assert meta["fold"] == "hotel" and meta["test_scene"] == "hotel"  # still a clean fold
    assert meta["candidates"] == real_load("hotel")[2]["candidates"]
    assert shine_cli.main(["finetune", "--fold", "eth", "--weights",
                           str(tmp_path / "hotel.msgpack"), "--out", str(tmp_path)]) == 1


def test_a_cut_run_leaves_its_last_finished_round(tmp_path, monkeypatch):
    """The weights are written as each round ends: a run stopped in round 2 (here a stub that
    raises there) leaves round 1's weights, marked unfinished."""
    import json

    import shine_cli

    def rounds(tree, *, params, on_round, **kw):
        on_round(jax.tree.map(lambda x: x + 1.0, params), {"rounds": [{"round": 1}]})
        raise KeyboardInterrupt  # the time limit, in round 2

    monkeypatch.setattr(ft, "finetune", rounds)
    assert shine_cli.main(["finetune", "--set", "finetune.imitation_problems=0",
                           "--out", str(tmp_path)]) == 130
    params, _, meta = checkpoint.load(tmp_path / "shine_finetuned.msgpack")
    shipped = checkpoint.load_shipped("all")[0]
    assert meta["finished"] is False and meta["report"]["rounds"] == [{"round": 1}]
    assert all(np.allclose(a, b + 1.0) for a, b in zip(jax.tree.leaves(params),
                                                       jax.tree.leaves(shipped), strict=True))
    assert json.loads((tmp_path / "finetune.json").read_text())["finished"] is False


@pytest.mark.slow
def test_the_decision_input_gives_the_steps_class_costs():
    from shine_cli import config
    from shine_lab import branches as br
    from shine_sim import env
    from shine_sim.evaluation import bench

    tree = config.shipped_base()
    held = br.Held(bench.make_planner("shine", tree.planner))
    scen = env.make_scenarios("crossflow", 0, 2, None)
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    d = jax.tree.map(np.asarray, br.collect(held, scen, tree.env, keys,
                                            config=br.BranchConfig(decisions=4)))
    e, s = d.valid.shape[:2]
    flat = jax.tree.map(lambda x: x.reshape((e * s,) + x.shape[2:]), (d.plant, d.crowd, d.pstate))
    episode = np.repeat(np.arange(e), s)
    feats = jax.jit(jax.vmap(lambda sc, p, c, ps: ft.decision_features(
        held, tree.env, sc, p, c, ps)))(jax.tree.map(lambda x: x[episode], scen), *flat)
    costs = np.asarray(jax.vmap(lambda f: network.cost(held.params, f, tree.planner.network))(
        feats))
    valid = d.valid.reshape(e * s, -1) & d.running.reshape(-1, 1)
    assert valid.sum() >= 4
    np.testing.assert_allclose(costs[valid], d.class_costs.reshape(e * s, -1)[valid], atol=1e-4)
