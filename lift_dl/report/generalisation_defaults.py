"""The generalisation report's sets and defaults, importable without torch: the ``lift report``
command line takes them as its defaults, :mod:`lift_dl.report.generalisation` as its own."""

#: The test sets, in the report's order (a set's place seeds its noise: new sets go last).
SETS = ("natural", "shepp_logan", "ellipses", "digits_small_dim", "garments_large_dim", "natural_full")
#: Test and tuning frames per set, photons per measurement pixel, FISTA-TV's weight grid and
#: iterations, the seed of the sets and their noise, frames per timed batch.
FRAMES, TUNE_FRAMES, PHOTONS, FISTA_WEIGHTS, FISTA_ITER, SEED, BATCH_SIZE = \
    16, 8, 100.0, (0.001, 0.003, 0.01, 0.03), 300, 0, 16
