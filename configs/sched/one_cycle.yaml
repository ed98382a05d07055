# AdaBins-style one cycle: cosine rise from lr/div_factor to lr over pct_start, cosine fall to
# lr/(div_factor*final_div_factor); optim.lr is the peak
name: one_cycle
pct_start: 0.3
div_factor: 25.0
final_div_factor: 100.0
