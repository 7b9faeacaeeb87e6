version: 1
name: official_ttt3r
description: "Inception3D/TTT3R streaming path (inference_recurrent_lighter): the pose token answers after a reset and the frame after a reset is a first frame; TTT3R's sigmoid gate"
backbone:
  name: cut3r
  config: null        # the weights' own configuration, else cut3r-512-dpt
  weights: null       # pass --weights FILE (a converted .safetensors); null = random weights
  options:
    encoder_rope_dtype: float16
    pose_query_after_reset: pose_token
    state_write_rule: masked
  adapter:
    reset_starts_stream: true
policy: ttt3r
stream: null
