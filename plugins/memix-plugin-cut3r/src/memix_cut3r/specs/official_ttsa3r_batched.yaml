version: 1
name: official_ttsa3r_batched
description: "anonus2357/ttsa3r batched path (_forward_impl): only frame 0 restarts the gate; the gate is not multiplied by img_mask & update after the first frame"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float16
    pose_query_after_reset: retriever
    state_write_rule: ttsa3r
  adapter:
    reset_starts_stream: false
policy: ttsa3r
stream: null
