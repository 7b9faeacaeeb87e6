# TTT3R: G = beta_t, the sigmoid of the mean state-to-image cross-attention logit.
version: 1
name: ttt3r
description: "TTT3R: soft gate beta_t from state-to-image cross-attention (full on the first frame)"
score: {name: dot}
partition: {name: contiguous}
selector: {name: all}
gate: {name: ttt3r}
writer: {name: single}
first_frame: full
seed: 0
