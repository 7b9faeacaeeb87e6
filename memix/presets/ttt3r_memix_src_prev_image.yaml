# Paper ablation (routing policy and score design), base = ttt3r_memix: routing score from the previous state and the projected image tokens, score(S_{t-1}, X_t).
version: 1
name: ttt3r_memix_src_prev_image
description: "TTT3R + MeMix ablation: score source (S_{t-1}, X_t)"
score: {name: dot, params: {state: previous, tokens: image}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
