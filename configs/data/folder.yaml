# Your own RGB-D frames (docs/data.md "folder"). Per split either a list file
# ('<rgb> <depth> [focal]' lines relative to root) or a scan of
# <root>/<split>/<rgb_dir> (or <root>/<rgb_dir>) paired by file stem with <depth_dir>.
name: folder
root: ???
train_list: null
val_list: null
test_list: null
rgb_dir: rgb
depth_dir: depth
depth_suffix: ""                 # depth stem = rgb stem + suffix (e.g. "_depth")
depth_scale: 0.001               # metres per PNG unit (0.001 = millimetres); .npy / float TIFF are metres
mask_out_of_range: true          # depth outside [min_depth, max_depth] -> 0 (invalid)
check_files: false
resize: false                    # true: resize frames to height x width (depth nearest, focal scaled)
height: 480
width: 640
focal: 518.8579                  # px at the stored size; a list's third column wins
min_depth: 1.0e-3
max_depth: 10.0
eval_crop: null                  # or eigen for 480x640 NYU-like frames
augment:
  rotate_deg: 2.5
  crop_height: null
  crop_width: null
  hflip: 0.5
  color:
    p: 0.5
    gamma: [0.9, 1.1]
    brightness: [0.75, 1.25]
    channel: [0.9, 1.1]
  cutdepth_p: 0.0
  cutdepth_max_width: 0.75
