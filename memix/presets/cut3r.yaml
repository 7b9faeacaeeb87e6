# CUT3R's own rule: every state token takes the candidate every frame (G = 1).
version: 1
name: cut3r
description: "CUT3R: full state update every frame (G = 1)"
score: {name: dot}
partition: {name: contiguous}
selector: {name: all}
gate: {name: none}
writer: {name: single}
first_frame: full
seed: 0
