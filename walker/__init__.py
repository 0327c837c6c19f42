"""mcloc walker: the paper's blind random-walk policy with Minecraft-like physics, recording pose-labelled
scenes into HDF5 shards and their manifest (``mcloc-gen``), and the readers of that dataset."""
