# TTT3R gate x MeMix Bottom-k mask, written back only in the last state-decoder layer.
version: 1
name: ttt3r_memix_last_layer
description: "ttt3r_memix with the last_layers writer (example plugin): blend in the last layer only"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: last_layers, params: {n: 1}}
first_frame: masked
