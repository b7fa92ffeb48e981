"""The reports' defaults, importable without torch: the ``lift report`` command line shows and
takes them, and each report's ``run()`` has them as its own, so the two cannot disagree."""

# ------------------------------------------------------------------ lift report generalisation
#: The test sets, in the report's order (a set's place seeds its noise: new sets go last).
SETS = ("natural", "shepp_logan", "ellipses", "digits_small_dim", "garments_large_dim", "natural_full")
#: Test and tuning frames per set, photons per measurement pixel, FISTA-TV's weight grid and
#: iterations, the seed of the sets and their noise, frames per timed batch.
FRAMES, TUNE_FRAMES, PHOTONS, FISTA_WEIGHTS, FISTA_ITER, SEED, BATCH_SIZE = \
    16, 8, 100.0, (0.001, 0.003, 0.01, 0.03), 300, 0, 16

# ------------------------------------------------------------------ lift report error-runtime
#: Test frames, timings per method (the best is kept), CPU threads for every method.
ER_FRAMES, ER_REPEAT, ER_THREADS = 200, 3, 1

# ------------------------------------------------------------------ lift report captures
#: Every k-th time row, onnxruntime threads, data-consistency iterations after the DANN (0: none),
#: Richardson-Lucy iterations of the + RL methods (the authors' 10).
CP_EVERY, CP_THREADS, CP_REFINE, CP_RL_ITERATIONS = 1, 2, 0, 10
