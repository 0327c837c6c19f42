"""mcloc baselines: the localizers the benchmark ships, each a plugin as a third party's would be — the
non-learned ones (uniform, context_prior, nearest_image, nearest_view), the paper's four learned models and
their MAP variants (``learned.py``), and the GQN networks with their training (``gqn``, ``mcloc-train``)."""
