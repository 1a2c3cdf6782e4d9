# The outcome of one plan request: what a client acts on.
# code >= 0: there is a plan (OK, or PARTIAL); code < 0: there is none, reason says why.

int8 OK = 0                   # every waypoint within tolerance
int8 PARTIAL = 1              # planned, but some waypoints are out of tolerance: clipped
                              #   to the closest reachable tip, or dropped (see residuals)
int8 UNREACHABLE = -1         # some waypoint is farther than tolerance from every
                              #   reachable tip, and the policy is reject (or drop left
                              #   nothing); waypoint = the worst one
int8 INVALID_INPUT = -2       # a NaN/inf position, or a malformed request
int8 WRONG_FRAME = -3         # a pose in a frame other than tendon_arm_base
int8 EMPTY_PATH = -4          # no waypoints
int8 INVALID_TOLERANCE = -5   # tolerance NaN, inf or negative
int8 INVALID_ORIENTATION = -6 # a quaternion of zero/NaN/non-unit norm
int8 UNSUPPORTED_ORIENTATION = -7  # a valid orientation other than the identity: goals are
                                   #   positions only, the identity means "unspecified"
int8 INVALID_OPTION = -8      # an unknown option value (PlanPath's unreachable_policy)

int8 code
string reason
int32 waypoint                # the waypoint the reason is about; -1 if none in particular
