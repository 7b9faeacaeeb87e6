# Paper ablation (routing policy and score design), base = ttt3r_memix: no token is ever written (k = 0): the state stays at its initial value.
version: 1
name: ttt3r_memix_no_update
description: "TTT3R + MeMix ablation: no update (selector none)"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: none}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
