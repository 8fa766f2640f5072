# One decision of the meta-controller: act reactively or plan with some horizon.
std_msgs/Header header
uint32 episode
uint32 meta_step

uint8 REACTIVE=0
uint8 SHORT=1
uint8 MEDIUM=2
uint8 LONG=3

# One of the constants above.
uint8 option
# Planning horizon in steps (0 for REACTIVE).
uint32 horizon

# Reactive uncertainty and distance feature at the decision state (raw values).
float64 uncertainty
float64 distance
# Reward charged for this option: the planning cost plus -1 per executed world step.
float64 cost

builtin_interfaces/Duration planning_time
uint32 steps_executed
uint32 nodes_expanded
# How the plan's search ended (goal, horizon, partial, budget, failed); empty for REACTIVE.
string plan_status

# The world actions executed, flattened: len(actions) == steps_executed * action_dim.
float64[] actions
uint32 action_dim

# True when the chosen option could not be carried out and a fallback was used.
bool fallback
string fallback_reason

# Interruptible plans (interrupt true): this meta-step ran the next action of a running plan
# (CONTINUE; option is the plan's), or its option interrupted a running plan.
bool continued
bool interrupted
