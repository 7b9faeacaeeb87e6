# Paper ablation (routing policy and score design), base = ttt3r_memix: cosine similarity instead of the dot product.
version: 1
name: ttt3r_memix_cos
description: "TTT3R + MeMix ablation: cosine score cos(candidate, image)"
score: {name: cos, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
