# What it takes to finish the task from the decided scene (known only with the guard on).

bool known                 # false: the guard was off and the fields below are unset
bool completable           # placements and set-asides can fill every goal
bool direct                # placements alone can (no set-aside needed)
uint32 set_asides          # the fewest set-asides when exact, else those of a greedy plan
uint32 lower_bound         # no plan needs fewer set-asides
bool exact                 # set_asides is the optimum
