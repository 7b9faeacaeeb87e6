version: 1
name: official_cut3r
description: "CUT3R/CUT3R numerics: float16 encoder RoPE, the retriever answers after a reset, state written where img_mask & update; the policy restarts after a reset"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float16
    pose_query_after_reset: retriever
    state_write_rule: masked
  adapter:
    reset_starts_stream: true
policy: cut3r
stream: null
