"""Data-parallel training: rays sharded over two (forced) CPU devices follow the one-device loss curve.

``XLA_FLAGS`` must be set before JAX starts, so the comparison runs in a child
interpreter; it prints one JSON line that the test checks.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

CHILD = textwrap.dedent(
    """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from rawnerf.nerf.training.devices import data_parallel_mesh, ray_sharding, replicate
    from rawnerf.nerf.model.field import FieldConfig
    from rawnerf.nerf.model.config import ModelConfig, OptimConfig
    from rawnerf.nerf.model.loss import TrainData
    from rawnerf.nerf.training.step import init_state, make_train_step
    from rawnerf.nerf.model.rays import Intrinsics
    from rawnerf.nerf.model.render import RenderConfig, SceneSpace

    rng = np.random.default_rng(0)
    n, h, w = 4, 12, 16
    images = rng.uniform(0.01, 0.3, (n, h, w, 3)).astype(np.float16)
    poses = np.tile(np.eye(4, dtype=np.float32)[None], (n, 1, 1))
    poses[:, 0, 3] = np.linspace(-0.1, 0.1, n)
    data = TrainData(jnp.asarray(images), jnp.asarray(poses), jnp.ones(n, jnp.float32), jnp.zeros(n, jnp.int32))
    cfg = ModelConfig(
        field=FieldConfig(resolution=(16, 16, 16), levels=2, features=4, hidden=16),
        render=RenderConfig(samples=8),
        optim=OptimConfig(lr_init=1e-2, lr_final=1e-3, warmup_steps=5, total_steps=30),
        rays_per_step=256,
    )
    space = SceneSpace("ndc", 1.0, 10.0, Intrinsics(16.0, 16.0, 8.0, 6.0, w, h), start=1.0)
    key = jax.random.PRNGKey(1)

    def run(step, state, data):
        losses = []
        for _ in range(30):
            state, m = step(state, data, key)
            losses.append(float(m["loss"]))
        return losses, state

    state0 = init_state(jax.random.PRNGKey(0), cfg, 1, np.full(3, 0.1))
    one, s1 = run(make_train_step(cfg, space, 0), state0, data)
    mesh = data_parallel_mesh()
    sharded_step = make_train_step(cfg, space, 0, ray_sharding(mesh))
    two, s2 = run(sharded_step, replicate(state0, mesh), replicate(data, mesh))
    hlo = jax.jit(sharded_step).lower(replicate(state0, mesh), replicate(data, mesh), key).compile().as_text()
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(s1.params), jax.tree_util.tree_leaves(s2.params)))

    # The same through train(), as rawnerf-train runs it: all local devices vs one.
    import dataclasses, sys, tempfile
    from pathlib import Path
    from rawnerf.dataset.ingest import IngestConfig, ingest
    from rawnerf.nerf.training.loop import RunConfig, train
    from rawnerf.synth.capture import make_capture, write_true_poses
    from rawnerf.synth.presets import preset_by_name

    root = Path(tempfile.mkdtemp())
    p = dataclasses.replace(preset_by_name("dark-room"), views=6, test_views=0, width=64, height=48, jpeg=False)
    make_capture(root / "capture", p, seed=1)
    write_true_poses(root / "capture")
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, holdout_every=5))
    curves, notes = {}, []
    for devices in (1, 0):
        run = RunConfig(steps=20, log_every=5, rays_per_step=256, devices=devices)
        res = train(root / "dataset", root / f"run{devices}", run, on_note=notes.append)
        curves[devices] = [h.loss for h in res.history]
    print(json.dumps({"devices": len(jax.devices()), "one": one, "two": two, "all_reduce": "all-reduce" in hlo,
                      "param_diff": diff, "train_one": curves[1], "train_all": curves[0], "notes": notes}))
    """
)


def test_two_devices_match_one() -> None:
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    # The partitioned step really splits the work: its gradients meet in an all-reduce.
    assert out["all_reduce"]
    one, two = np.asarray(out["one"]), np.asarray(out["two"])
    assert one[-1] < 0.8 * one[0]  # it trains
    # Same rays, same maths; only the order of the float32 sums differs.
    np.testing.assert_allclose(two, one, rtol=1e-5)  # measured: 2e-7
    assert out["param_diff"] < 1e-5
    # train() shards by default when the host has several devices, and says so.
    assert any("2 devices" in n for n in out["notes"]), out["notes"]
    np.testing.assert_allclose(out["train_all"], out["train_one"], rtol=1e-5)
