# A decision of pickgraph/1's decide: pick object and put it at target.

# status: ok (pick object, put it at target by action), done (every goal is filled), deadlock
# (no move can finish the task), no_goals (the scene has no goal: a goal configuration sent as
# the current scene, most likely)
string STATUS_OK="ok"
string STATUS_DONE="done"
string STATUS_DEADLOCK="deadlock"
string STATUS_NO_GOALS="no_goals"
# action, with status ok: place (into goal) or set_aside (onto a free spot of the table)
string ACTION_PLACE="place"
string ACTION_SET_ASIDE="set_aside"

std_msgs/Header header     # stamp: the instant decided on; frame_id: the world frame
string status              # one of STATUS_*
string action              # one of ACTION_* with STATUS_OK, else empty
Entity object              # the cube to pick; empty id unless STATUS_OK
Entity goal                # the goal it fills; empty id for a set-aside
geometry_msgs/Pose target  # where to put the object: the goal's pose, or a free table spot
Outlook outlook
Score[] object_scores
Score[] goal_scores
bool corrected             # the guard replaced the network's choice (every set-aside is)
string correction          # why
string model_id
string instance            # the service instance that decided
string request_id
