# GLPDepth: lr rises as (t/half)^0.9 from 0.3 lr (3e-5 of 1e-4) to lr over the first half of the
# steps and falls as lr - 0.7 lr (t/half - 1)^0.9 over the second (GLPDepth's train.py);
# half = total/2 from the real step count (GLPDepth issue #13)
name: glpdepth
power: 0.9
min_lr_ratio: 0.3
