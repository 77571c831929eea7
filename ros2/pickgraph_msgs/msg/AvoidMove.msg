# A move the cell cannot carry out (its motion was refused): the guard chooses another.

string STAGE_PLACE="place"
string STAGE_PICK="pick"

string object              # the object's id
string goal                # the goal's id; empty: the object's set-aside
bool has_target            # a set-aside's refused table spot is given in target
geometry_msgs/Point target
string blocker             # the cube the refusal names as in the way; empty: none
string stage               # STAGE_PLACE (empty means it) or STAGE_PICK (no move of the object at all)
string reason              # why, for the decision's correction
