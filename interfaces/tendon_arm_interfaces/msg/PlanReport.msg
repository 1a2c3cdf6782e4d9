# Published on plan_status for every request to the nav_msgs/GetPlan `plan` service
# and every path_request, so that a standard client can read why a plan failed.

std_msgs/Header header              # when the request was answered
string request                      # "plan" or "path_request"
builtin_interfaces/Time request_stamp  # the key: the request's goal (plan) or path
                                       #   (path_request) header stamp
geometry_msgs/PoseStamped goal      # the requested goal (last waypoint of a path_request)
PlanStatus status
float64[] residuals                 # m, per planned waypoint (empty without a plan)
