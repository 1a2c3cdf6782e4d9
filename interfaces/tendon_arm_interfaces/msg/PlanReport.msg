# Published on plan_status for every plan request the ik node answers: the
# nav_msgs/GetPlan `plan` service, path_request and plan_path, so that a client of the
# standard interfaces can read why a plan failed.

std_msgs/Header header                 # when the request was answered
string request                         # "plan", "path_request" or "plan_path"
builtin_interfaces/Time request_stamp  # the key: the header stamp of the request's goal
                                       #   (plan) or path (path_request, plan_path)
geometry_msgs/PoseStamped goal         # the requested goal (plan), or the last waypoint
PlanStatus status
float64[] residuals                    # m, |achieved - requested| per requested waypoint
                                       #   (empty when the request was refused unsolved)
