"""rawnerf's benchmarks: scripts that measure the library, and the baselines and oracles only they need.

Nothing here is installed with rawnerf: ``bench`` is a package of the repository,
imported from its root. Each script (``bench/NAME.py``) prints a table and writes
``bench/results/NAME.json``; its docstring says what it measures, its options and
how long it takes. The modules without a ``__main__`` are shared by the scripts
(:mod:`.common`, :mod:`.scoring`) or are the baselines and oracles they compare
against, which the library itself never uses (the tests use them too):

- :mod:`.reference`: the RawNeRF paper's model (big MLP, coarse-to-fine sampling);
- :mod:`.depth_maps`: depth scoring against ground truth, OpenCV's semi-global
  matching stereo baseline;
- :mod:`.colour_oracle`: synthetic raws whose correct develop is known (colour-science);
- :mod:`.damaged_corpus`: the damaged-input corpus and its worker-process harness.

The dependencies only the benchmarks need are rawnerf's ``bench`` extra. From the
repository root::

    .venv/bin/pip install -e '.[bench]' --config-settings editable_mode=strict
    .venv/bin/python -m bench.NAME [--help]

Scripts run as modules (``python -m bench.NAME``) so that they import each other
as one package; the tests import them the same way (``import bench.extremes``).
"""
