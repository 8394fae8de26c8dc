"""Time one leave-one-out training fold (candidate generation + optax epochs) on the default device.

    python -m benchmarks.train_timing --test-scene zara1 --out DIR [--set train.max_problems=N]

Writes DIR/train_timing.json: seconds for problem loading, candidate generation (per epoch) and
training (per epoch), problems per second, and the device. The full fold is epochs x (candidates +
training) plus validation.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks.common import add_config_arguments, config_dict, resolve, write_report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--test-scene", default="zara1")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--chunk", type=int, default=1024, help="problems per jitted guidance batch")
    p.add_argument("--out", type=Path, required=True)
    add_config_arguments(p)  # train.*: e.g. --set train.max_problems=N
    args = p.parse_args(argv)
    from shine_cli.config import offline_base

    tree = resolve(args, offline_base())

    from shine_jax import network
    from shine_train import candidates as cand
    from shine_train import eth_ucy, fit

    t0 = time.time()
    split = eth_ucy.leave_one_out(args.test_scene)
    probs = fit.load_problems(split.train, args.data_dir, tree.train.max_problems)
    t_load = time.time() - t0
    key = jax.random.PRNGKey(0)
    t0 = time.time()
    c = cand.generate(key, probs, chunk=args.chunk)
    t_cand_first = time.time() - t0
    t0 = time.time()
    c = cand.generate(jax.random.PRNGKey(1), probs, chunk=args.chunk)
    t_cand = time.time() - t0

    config = tree.train
    params = network.init_params(key)
    opt = fit.make_optimiser(config)
    state = opt.init(params)
    step = fit.make_step(opt, config, network.NetworkConfig())

    usable = np.flatnonzero(c.valid.any(-1))
    n_batches = len(usable) // config.batch_size
    pd, cd = fit.as_dicts(probs, c, usable[:config.batch_size])
    t0 = time.time()
    jax.block_until_ready(step(params, state, pd, cd, key))
    t_compile = time.time() - t0
    t0 = time.time()
    for b in range(n_batches):
        idx = usable[b * config.batch_size:(b + 1) * config.batch_size]
        pd, cd = fit.as_dicts(probs, c, idx)
        params, state, loss = step(params, state, pd, cd, jax.random.fold_in(key, b))
    jax.block_until_ready(loss)
    t_epoch = time.time() - t0
    result = {
        "device": jax.devices()[0].device_kind, "test_scene": args.test_scene,
        "config": config_dict(tree),
        "n_problems": len(probs), "load_s": round(t_load, 2),
        "candidates_first_s": round(t_cand_first, 2), "candidates_s": round(t_cand, 2),
        "candidates_per_s": round(len(probs) / t_cand, 1),
        "train_step_compile_s": round(t_compile, 2), "train_epoch_s": round(t_epoch, 2),
        "batches": n_batches,
        "fold_estimate_s_10_epochs": round(10 * (t_cand + t_epoch), 1),
    }
    print(json.dumps(result, indent=2))
    write_report(args.out, "train_timing.json", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
