"""rawnerf: camera raw bursts to a neural radiance field and back to developed HDR images.

Sub-packages (each a folder at the repository root, mapped here by ``package-dir``):

- :mod:`rawnerf.rawio`: raw (DNG and other LibRaw formats) and EXR input/output.
- :mod:`rawnerf.isp`: the develop pipeline, camera RGB -> display sRGB or linear HDR.
- :mod:`rawnerf.synth`: synthetic raw captures with exact ground truth.
- :mod:`rawnerf.cli`: the ``rawnerf-*`` commands, thin wrappers over the above.

Importing this package is cheap: it pulls in no numerical library.
"""

__version__ = "0.1.0"
