# An episode's start, pause, resume or end (tracking summary), and the update on its batch
# (learner metrics). The update of episode k runs while episode k+1 is collected, so its
# EVENT_UPDATE comes after episode k+1's EVENT_START.
uint8 EVENT_START=0      # episode started
uint8 EVENT_END=1        # episode finished (terminated or truncated); summary fields filled
uint8 EVENT_PAUSE=2      # safety took over (SHUTOFF, ESTOP, STALE): episode no longer counted
uint8 EVENT_RESUME=3     # supervisor re-armed: learning continues
uint8 EVENT_ABORT=4      # episode dropped (not used for learning)
uint8 EVENT_UPDATE=5     # the PPO update on this episode's batch finished: learner fields filled

std_msgs/Header header
string run_id                 # run folder name
uint32 episode                # episode index within the run (counts learning episodes)
uint8 event                   # EVENT_*
string end_reason             # "truncated" (time limit), "terminated" (e-stop), "aborted: <why>", "" otherwise
string trajectory             # e.g. "sine 0.10 Hz" or "chirp 0.05-0.35 Hz"
float64 frequency_hz          # trajectory frequency [Hz] (start frequency for a chirp)
uint32 seed                   # seed of the episode's trajectory draw
uint32 policy_version         # policy weights used in this episode
bool used_for_learning        # false for aborted or evaluation episodes
uint32 steps                  # control steps in the episode
float64 episode_reward        # sum of -(F_d - F)^2 / D over the episode
float64 mae_n                 # mean absolute force error [N]
float64 max_overshoot_pct     # max |F| beyond the desired amplitude, in % of the amplitude
float64 entropy               # policy entropy after the update of this episode's batch
float64 approx_kl             # approximate KL between old and new policy
float64 clip_fraction         # fraction of samples with a clipped ratio
float64 explained_variance    # of the value function on this batch
float64 lr                    # learning rate used for the update
float64 loss_policy           # policy (surrogate) loss
float64 loss_value            # value loss
float64 kl_coeff              # adaptive KL coefficient after the update
uint32 safety_events          # safety interventions during the episode (boundary, stale, e-stop, shutoff)
uint32 overridden_steps       # steps whose applied current differed from the policy's request
float64 wall_time_s           # wall-clock duration of the episode [s]
float64 sim_time_s            # duration in ROS time (simulated or real) [s]
