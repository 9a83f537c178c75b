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
    import json, dataclasses, tempfile
    from pathlib import Path
    import jax, jax.numpy as jnp, numpy as np
    from rawnerf.dataset.ingest import IngestConfig, ingest
    from rawnerf.nerf.training.config import RunConfig
    from rawnerf.nerf.training.loop import train
    from rawnerf.nerf.training.plan import plan_run
    from rawnerf.synth.capture import make_capture, write_true_poses
    from rawnerf.synth.presets import preset_by_name

    root = Path(tempfile.mkdtemp())
    p = dataclasses.replace(preset_by_name("dark-room"), views=6, test_views=0, width=64, height=48, jpeg=False)
    make_capture(root / "capture", p, seed=1)
    write_true_poses(root / "capture")
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, holdout_every=5))

    # train() as rawnerf-train runs it: all local devices vs one.
    curves, notes = {}, []
    for devices in (1, 0):
        run = RunConfig(steps=20, log_every=5, rays_per_step=256, devices=devices)
        res = train(root / "dataset", root / f"run{devices}", run, on_note=notes.append)
        curves[devices] = [h.loss for h in res.history]

    # The two steps themselves, each loss and the parameters after 30 steps (jit's cache holds
    # both steps already: the same models, scene and shapes as the runs above).
    def direct(devices):
        plan = plan_run(root / "dataset", root / f"direct{devices}", RunConfig(steps=30, rays_per_step=256, devices=devices))
        step, state = plan.make_step(plan.model), plan.origin.state
        losses = []
        for _ in range(30):
            state, m = step(state, plan.data, plan.base_key)
            losses.append(float(m["loss"]))
        return plan, step, state, losses

    _, _, s1, one = direct(1)
    plan, sharded, s2, two = direct(0)
    # The very program that ran (the step is a partial of one jitted function): the persistent cache has it.
    hlo = sharded.func.lower(plan.origin.state, plan.data, plan.base_key, **sharded.keywords).compile().as_text()
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(s1.params), jax.tree_util.tree_leaves(s2.params)))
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
    # Measured 2.8e-5 after 30 steps of the fast model: Adam's normalised updates carry the
    # sums' rounding into every parameter whose gradient is near 0.
    assert out["param_diff"] < 1e-4
    # train() shards by default when the host has several devices, and says so.
    assert any("2 devices" in n for n in out["notes"]), out["notes"]
    np.testing.assert_allclose(out["train_all"], out["train_one"], rtol=1e-5)
