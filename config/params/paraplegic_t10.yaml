# ROS parameters of every node for the subject profile 'paraplegic_t10' (node_name: ros__parameters: form).
# Load with:  --ros-args --params-file config/params/paraplegic_t10.yaml
# The subject's model, recruitment and stimulation calibration are in config/subjects/paraplegic_t10.yaml.

plant:
  ros__parameters:
    subject_profile: paraplegic_t10

controller:
  ros__parameters:
    subject_profile: paraplegic_t10

stimulator_bridge:
  ros__parameters:
    subject_profile: paraplegic_t10
