"""Training: from a dataset to a run directory.

- :mod:`.config`: the run's settings (no JAX); :mod:`.presets`, :mod:`.auto`: model
  sizes and the measured choice among them;
- :mod:`.plan`: the run planned before it starts (preset, devices, the optional
  parts the data calls for: :mod:`.analysis`, :mod:`.probe`);
- :mod:`.data`: the frames on the device; :mod:`.step`: the jitted train step;
  :mod:`.optim`: the optimiser; :mod:`.devices`: data-parallel sharding;
- :mod:`.loop`: the loop, with :mod:`.health` (non-finite steps, restores) and
  :mod:`.checkpoint` (atomic, checksummed checkpoints);
- :mod:`.rundir`: the run directory (its layout, ``config.json``, the log) and a
  trained run read back from it.
"""
