# TTT3R gate with a MeMix-style mask that writes the 75% most-changed state tokens.
version: 1
name: ttt3r_state_delta
description: "TTT3R gate x top-k of the state_delta score (example plugin)"
score: {name: state_delta, params: {p: 2.0}}
selector: {name: top_k, params: {k: 0.75}}
gate: {name: ttt3r}
first_frame: full
