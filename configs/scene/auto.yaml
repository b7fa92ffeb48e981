# @package _global_
# scene=auto: lift_dl.scenes.detect_scene reads the input and picks one of the others.
scene_name: auto
stages: {}
