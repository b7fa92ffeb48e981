# Training pairs. The scenes and the noise come from the top-level `source` and
# `noise` groups (as for data_gen); files go to `dir` (default <run folder>/data)
# and are generated there on first use.
n_train: 4000
n_val: 200
n_test: 200
batch_size: 16
num_workers: 0
gen_workers: 2          # processes rendering the dataset files (0: in this process, as sweep jobs must)
dir: null               # folder with train/val/test.h5; null: <run folder>/data
allow_other_source: false   # true: read val/test (and train) files in `dir` made with other scenes than the
                        # run's `source` (another name or any other option), with a warning listing the
                        # differences; false refuses them, naming every key that differs
seed: null              # seed the files in `dir` are made with (and checked against); null: the run's `seed`.
                        # Pairs rendered on the fly follow `seed`: seed=1 data.seed=0 is another training
                        # run scored on the seed-0 val/test files
on_the_fly: false       # training pairs rendered on the fly (SyntheticPairs, n_train per epoch)
fresh_each_epoch: true  # on the fly: new pairs every epoch (false: the same n_train pairs)
scene_reuse: 1          # on the fly: pairs per rendered scene (1..8; n_train a multiple): the copies after the
                        # first under distinct 90-degree rotations / flips, each with its own noise
scene_transforms: all   # with scene_reuse > 1: all (any rotation / flip) or family (only those that keep the scene
                        # in its family: all 8 for transient scenes, the left-right mirror for garments, none for
                        # digits; a copy left without one is a freshly drawn scene of the same family)
measurements: null      # measurement-only data (no images; needs trainer.loss=measurement_only): an .h5
                        # holding `measurements`, a capture .mat or a folder of captures (camera=capture_*)
deconvolve: false       # true: scenes blurred by the capture camera's calibrated PSF before they are
                        # measured, targets sharp: the model outputs the deconvolved image
