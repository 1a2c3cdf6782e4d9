# A tension tolerance of one joint, like control_msgs/JointTolerance in tension space.
# tension: the largest |actual - desired| tension (N) allowed;
#   0 = the server's default, -1 = not checked for this joint.

string name
float64 tension
