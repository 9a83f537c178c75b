"""The model: what is fitted and how it predicts a raw pixel.

- :mod:`.field`: the grid field (dense or hashed levels, a tiny MLP, exp radiance);
- :mod:`.rays`, :mod:`.render`: rays through pixels, the NDC / contracted scene
  space, sampling and volume rendering; :mod:`.proposal`: the proposal density grid;
- :mod:`.rawloss`: the camera's observation (exposure, calibration, clipping at
  white) and RawNeRF's weighted raw loss;
- the optional parts, one module each: :mod:`.sites` (sensor sampling),
  :mod:`.transient` (NeRF-W transient head), :mod:`.appearance` (per-image gains),
  :mod:`.maskhead` (object masks), :mod:`.poserefine` (camera corrections);
- :mod:`.config`: the model's frozen config; :mod:`.loss`: the loss of a batch;
  :mod:`.images`: whole-image renderers.
"""
