# Paper ablation (routing policy and score design), base = ttt3r_memix: routing score from the candidate state and the decoded image tokens, score(S_hat_t, Y_t).
version: 1
name: ttt3r_memix_src_cand_decoded
description: "TTT3R + MeMix ablation: score source (S_hat_t, Y_t)"
score: {name: dot, params: {state: candidate, tokens: decoded}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
