# NYU Depth V2 labeled set read straight from nyu_depth_v2_labeled.mat (h5py, lazily) with the
# official splits.mat: 795 train / 654 test frames. No extraction step needed.
name: nyu_mat
root: ???                        # folder holding the two files (not needed when both paths below are absolute)
labeled: nyu_depth_v2_labeled.mat
splits: splits.mat
depth: raw                       # raw = rawDepths (holes = 0, the standard test ground truth) | filled = depths
height: 480
width: 640
focal: 518.8579
min_depth: 1.0e-3
max_depth: 10.0
eval_crop: eigen
val:                             # held-out scenes of the 795 training frames
  fraction: 0.1
  seed: 0
  scenes: null
  max_samples: null
  exclude_from_train: true
augment:
  rotate_deg: 2.5
  crop_height: 448
  crop_width: 576
  hflip: 0.5
  color:
    p: 0.5
    gamma: [0.9, 1.1]
    brightness: [0.75, 1.25]
    channel: [0.9, 1.1]
  cutdepth_p: 0.25
  cutdepth_max_width: 0.75
