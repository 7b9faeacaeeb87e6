# Paper ablation (routing policy and score design), base = ttt3r_memix: the mean state-to-image cross-attention logit (TTT3R's statistic before its sigmoid) as the score.
version: 1
name: ttt3r_memix_attn
description: "TTT3R + MeMix ablation: attention-logit score"
score: {name: attn, params: {state: candidate}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
