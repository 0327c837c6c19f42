"""Project-wide pieces that every mcloc package shares: the error base (:mod:`.errors`), atomic file writes
(:mod:`.files`), the progress bar (:mod:`.progress`) and the exact box downscaling of frames (:mod:`.downscale`)."""
