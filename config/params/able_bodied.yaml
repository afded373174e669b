# ROS parameters of every node for the subject profile 'able_bodied' (node_name: ros__parameters: form).
# Load with:  --ros-args --params-file config/params/able_bodied.yaml
# The subject's model, recruitment and stimulation calibration are in config/subjects/able_bodied.yaml.

plant:
  ros__parameters:
    subject_profile: able_bodied

controller:
  ros__parameters:
    subject_profile: able_bodied

stimulator_bridge:
  ros__parameters:
    subject_profile: able_bodied
