"""The model: what is fitted, and how it predicts the raw pixel a camera recorded.

- :mod:`.field`: the grid field (dense or hashed levels, a tiny MLP, exp radiance);
- :mod:`.rays`, :mod:`.render`: rays through pixels, the NDC / contracted scene
  space, sampling and volume rendering; :mod:`.proposal`: the proposal density grid;
- :mod:`.camera`: the camera's observation (exposure, per-group calibration,
  per-image gains, clipping at white), for training (JAX) and scoring (numpy);
  :mod:`.rawloss`: RawNeRF's weighted raw loss;
- the optional parts, one module each with its config, parameters, loss terms and
  decision (:mod:`.parts` lists them and keys the decisions): :mod:`.sites` (sensor
  sampling), :mod:`.transient` (NeRF-W transient head), :mod:`.appearance`
  (per-image gains), :mod:`.maskhead` (object masks), :mod:`.poserefine` (camera
  corrections);
- :mod:`.config`: the model's frozen config; :mod:`.loss`: the loss of a batch of
  rays; :mod:`.images`: whole-image renderers.

Nothing here imports :mod:`rawnerf.nerf.training` or :mod:`rawnerf.nerf.outputs`.
"""
