version: 1
name: official_ttt3r_batched
description: "Inception3D/TTT3R batched path (_forward_impl): only frame 0 is a first frame, the retriever answers after a reset; TTT3R's sigmoid gate"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float16
    pose_query_after_reset: retriever
    state_write_rule: masked
  adapter:
    reset_starts_stream: false
policy: ttt3r
stream: null
