# NYU Depth V2 as DenseDepth's nyu_data.zip (Kaggle "nyu-depth-v2"), unpacked into root:
#   <root>/data/nyu2_train.csv, <root>/data/nyu2_train/<scene>_out/<n>.jpg + <n>.png   (50,688 pairs)
#   <root>/data/nyu2_test.csv,  <root>/data/nyu2_test/<id>_colors.png + <id>_depth.png  (654 pairs)
# csv rows are relative to root. Depth encodings (docs/data.md):
#   train: 8-bit PNG, 0..255 = 0..10 m  -> metres = v / 255 * u8_depth_max
#   test: 16-bit PNG in millimetres     -> metres = v / 1000
name: nyu_densedepth
root: ???
train_csv: data/nyu2_train.csv
test_csv: data/nyu2_test.csv
train_depth_encoding: u8_scaled   # mm | u8_scaled | auto (by PNG bit depth) | <metres per unit>
test_depth_encoding: mm
u8_depth_max: 10.0
check_files: false
height: 480
width: 640
focal: 518.8579
min_depth: 1.0e-3
max_depth: 10.0
eval_crop: eigen
val:
  fraction: 0.05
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
