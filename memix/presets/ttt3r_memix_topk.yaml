# Paper ablation (routing policy and score design), base = ttt3r_memix: write the k best-aligned tokens instead of the least aligned (starves most tokens).
version: 1
name: ttt3r_memix_topk
description: "TTT3R + MeMix ablation: Top-k instead of Bottom-k (k = 708 of 768)"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: top_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
