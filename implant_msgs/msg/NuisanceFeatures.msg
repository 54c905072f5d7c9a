# Nuisance features appended to the agent's observation in the causal-confusion experiments.
# header.stamp is the stamp of the joint_states message (state) these features belong to.
std_msgs/Header header

# action_nuisance (features = previous action, or noise in test mode) or
# state_nuisance (features = [1.0] when forward velocity exceeds the threshold in train mode, else [0.0]).
string kind
# train (confounded, as during training) or test (confounding removed).
string mode
# The features, as implant_core.observations.ObservationModel.nuisance computes them.
float64[] features
