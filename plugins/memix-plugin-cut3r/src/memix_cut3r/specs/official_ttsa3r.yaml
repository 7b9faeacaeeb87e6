version: 1
name: official_ttsa3r
description: "anonus2357/ttsa3r streaming path (forward_recurrent): the gate restarts after a reset and is not multiplied by img_mask & update after the first frame"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float16
    pose_query_after_reset: retriever
    state_write_rule: ttsa3r
  adapter:
    reset_starts_stream: true
policy: ttsa3r
stream: null
