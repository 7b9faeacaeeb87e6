# TTSA3R: G = tau * sigma, its temporal and spatial terms (per-stream memory, reset with the stream).
version: 1
name: ttsa3r
description: "TTSA3R: temporal x spatial soft gate (full on the first frame)"
score: {name: dot}
partition: {name: contiguous}
selector: {name: all}
gate: {name: ttsa3r}
writer: {name: single}
first_frame: full
seed: 0
