version: 1
name: official_memix_ttt3r
description: "dongjiacheng06/MeMix (inference_recurrent) with TTT3R's gate times the Bottom-k mask: float32 encoder RoPE, the gates ignore resets"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float32
    pose_query_after_reset: retriever
    state_write_rule: masked
  adapter:
    reset_starts_stream: false
policy: ttt3r_memix
stream: null
