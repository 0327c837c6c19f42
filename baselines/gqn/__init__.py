"""The paper's learned localizers (appendix B of Rosenbaum et al.) and their training, ``mcloc-train``.

``nets/``: representation, patch attention, DRAW generator, localization network; :mod:`.models`: the four
models; :mod:`.presets`: sizes; :mod:`.data`: the training cache and batches; :mod:`.train`: the loop;
:mod:`.checkpoint`: safe checkpoints; :mod:`.cli`: ``mcloc-train``. The benchmark plugins are in
:mod:`baselines.learned`.
"""
