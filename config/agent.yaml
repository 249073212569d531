# Parameters of the sea_agent nodes (ROS 2 `node_name: ros__parameters:` layout).
# formulation.* (the paper's learning problem), ppo.* (the algorithm; defaults = the "paper" preset:
# the paper's Table I, else RLlib's PPO defaults it left unchanged) and prune.* (the paper's pruning
# heuristic) are declared from sea_agent.config.param_specs(); each comment says where the value comes
# from. With ppo.preset: torchrl the other ppo.* defaults become TorchRL's (PPOConfig.torchrl);
# values written here override either preset. Floats keep a '.' (5.0e-05): YAML reads 5e-05 as text.
trainer:
  ros__parameters:
    # ---- formulation -------------------------------------------------------------------------------
    # Policy query rate; paper Sec. IV: the policy is queried at 100 Hz [Hz]
    formulation.control_rate_hz: 100.0
    # Episode length; paper Sec. IV: an episode lasts one minute [s]
    formulation.episode_seconds: 60.0
    # Amplitude of the desired force F_d; paper Sec. IV: 50 N [N]
    formulation.force_amplitude_n: 50.0
    # Lowest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz [Hz]
    formulation.freq_min_hz: 0.05
    # Highest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz [Hz]
    formulation.freq_max_hz: 0.35
    # Training F_d: random_sine (paper: frequency drawn uniformly per episode), sine (fixed sine_frequency_hz) or chirp
    formulation.trajectory: random_sine
    # Frequency for trajectory=sine; paper Fig. 5a evaluates 0.1 Hz [Hz]
    formulation.sine_frequency_hz: 0.1
    # Chirp start frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz [Hz]
    formulation.chirp_start_hz: 0.05
    # Chirp end frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz [Hz]
    formulation.chirp_end_hz: 0.35
    # D in r = -(F_d - F)^2 / D; paper eq. (2): D = 1e6 (episode reward in [-30, 0]) [N^2]
    formulation.reward_divisor: 1.0e+06
    # Saturation of the commanded current; paper Sec. II-D: +-0.75 A [A]
    formulation.current_limit_a: 0.75
    # q is saturated to +-this in the observation; paper Sec. II-D: +-0.25 rad [rad]
    formulation.obs_q_limit_rad: 0.25
    # Run seed: network init, action sampling, per-episode trajectory draws (ours)
    formulation.seed: 0
    # Residual learning: the command is this base controller's plus the policy's bounded residual, and the observation gets the base's command (none: the paper's formulation; tuned-pid: config/pid_tuned.yaml's PID; dob: config/pid_dob.yaml's DOB + PID, the residual added after its compensation) (ours)
    formulation.residual_base: none
    # Bound of the residual: the policy's action +-1 maps to +-this, added to the base's command before the current limit (ours) [A]
    formulation.residual_limit_a: 0.25
    # ---- ppo ---------------------------------------------------------------------------------------
    # Which preset the defaults come from: paper (RLlib PPO as the paper ran it) or torchrl (TorchRL sota-implementations/ppo mujoco)
    ppo.preset: paper
    # Discount factor; paper Table I: 0.99
    ppo.gamma: 0.99
    # GAE lambda; RLlib default lambda_=1.0
    ppo.gae_lambda: 1.0
    # Surrogate clip range; RLlib default clip_param=0.3
    ppo.clip_epsilon: 0.3
    # Adaptive KL penalty term in the loss; RLlib default (kl_coeff > 0)
    ppo.use_kl_penalty: true
    # Initial KL coefficient; RLlib default kl_coeff=0.2
    ppo.kl_coeff_init: 0.2
    # KL target of the adaptation; RLlib default kl_target=0.01
    ppo.kl_target: 0.01
    # Raise the coefficient when KL > this x kl_target; RLlib update_kl
    ppo.kl_raise_above: 2.0
    # Factor applied on a raise; RLlib update_kl: x1.5
    ppo.kl_raise_factor: 1.5
    # Lower the coefficient when KL < this x kl_target; RLlib update_kl
    ppo.kl_lower_below: 0.5
    # Factor applied on a lowering; RLlib update_kl: x0.5
    ppo.kl_lower_factor: 0.5
    # SGD passes over each train batch; RLlib default num_sgd_iter=30
    ppo.num_epochs: 30
    # SGD minibatch; RLlib default sgd_minibatch_size=128 [steps]
    ppo.minibatch_size: 128
    # Min steps per update, in complete episodes; paper Table I: 512 with batch mode complete episodes (one update per 60 s episode) [steps]
    ppo.train_batch_size: 512
    # Value clipping: rllib (clamp the squared error at value_clip, RLlib vf_clip_param), ppo2 (clip V around the old V, TorchRL clip_value) or none
    ppo.value_clip_mode: rllib
    # Value clip threshold; RLlib default vf_clip_param=10.0
    ppo.value_clip: 10.0
    # Value loss weight; RLlib default vf_loss_coeff=1.0
    ppo.value_loss_coeff: 1.0
    # Value distance (TorchRL loss_critic_type); RLlib: squared error
    ppo.value_loss_type: l2
    # Entropy bonus weight; RLlib default entropy_coeff=0.0
    ppo.entropy_coeff: 0.0
    # Gradient-norm clip, 0 = none; RLlib default grad_clip=None
    ppo.max_grad_norm: 0.0
    # Advantage standardisation: batch (over each train batch, RLlib PPO standardize_fields=['advantages']), minibatch (TorchRL ClipPPOLoss normalize_advantage) or none
    ppo.advantage_norm: batch
    # Recompute GAE with the current critic before every epoch (TorchRL sota) instead of once per batch (RLlib postprocessing)
    ppo.gae_every_epoch: false
    # Hidden layers of each net; paper Table I: [256, 256]
    ppo.hidden_layers: 2
    # Units per hidden layer; paper Table I: [256, 256]
    ppo.hidden_units: 256
    # Hidden activation; paper Table I: tanh
    ppo.activation: tanh
    # Weight init: normc (RLlib: normc 1.0 hidden, 0.01 outputs) or orthogonal (TorchRL sota)
    ppo.init: normc
    # Initial log-std (bias of the log-std output); RLlib: 0 (zero bias, normc 0.01 weights: std ~ 1 = one full current limit)
    ppo.init_log_std: 0.0
    # Lower bound of the state-dependent log-std (ours: numerical safety; RLlib leaves it unbounded)
    ppo.log_std_min: -10.0
    # Upper bound of the state-dependent log-std (ours, see log_std_min)
    ppo.log_std_max: 2.0
    # Learning rate at episode 0; paper Table I: 5e-5
    ppo.lr_start: 5.0e-05
    # Learning rate at lr_mid_episode; paper Table I: 5e-6 at 1280
    ppo.lr_mid: 5.0e-06
    # Episode of lr_mid (linear from lr_start); paper Table I: 1280
    ppo.lr_mid_episode: 1280
    # Learning rate at lr_end_episode and after; paper Table I: 1e-7 by 2048
    ppo.lr_end: 1.0e-07
    # Episode of lr_end (linear from lr_mid); paper Table I: 2048
    ppo.lr_end_episode: 2048
    # Hold lr_start until this episode, then the decay above shifted by it; paper Sec. V: lr_beta delays the decay until episode 500 (0: lr_alpha, Table I)
    ppo.lr_decay_start_episode: 0
    # Adam epsilon; RLlib: torch.optim.Adam default 1e-8
    ppo.adam_eps: 1.0e-08
    # Observation normalisation: running (mean/std over all past episodes, frozen during one, like RLlib's MeanStdFilter) or none (RLlib's default NoFilter)
    ppo.obs_norm: running
    # Clip of the normalised observation; RLlib MeanStdFilter clip=10
    ppo.obs_norm_clip: 10.0
    # Steps where safety changed the action: mask (out of the policy loss, kept for the value target) or keep (learn as if sampled) (ours)
    ppo.override_handling: mask
    # An episode cut at the time limit bootstraps from V(next obs) (ours, TorchRL truncated); false: it ends as terminated, as RLlib's ExternalEnv ran the paper
    ppo.bootstrap_timeout: true
    # Reshuffle the minibatches every epoch (ours, TorchRL); false: fixed unshuffled slices in batch order, as RLlib ran the paper
    ppo.shuffle_minibatches: true
    # torch threads in the learner process (ours: 2 cores also run the 100 Hz graph)
    ppo.learner_num_threads: 1
    # Nice increment of the learner process, so the 100 Hz graph wins the CPU (ours)
    ppo.learner_nice: 10
    # Precision of the fused update's hidden-to-hidden matrix products: fp32, or bf16 with fp32 accumulation, master weights, Adam state, first layer, heads and losses; bf16 needs a CPU with AVX-512 BF16 or AMX, else it runs fp32 with a warning; the TorchRL path is always fp32 (ours)
    ppo.matmul_precision: fp32
    # ---- prune -------------------------------------------------------------------------------------
    # Stop a run that trips the heuristic (paper Sec. IV-A used it by hand)
    prune.enabled: false
    # Only the first N minutes of training are judged; paper: 90 min [min]
    prune.window_minutes: 90.0
    # KL spike threshold; paper: KL beyond 0.02
    prune.kl_threshold: 0.02
    # Prune after this many KL spikes in the window; paper: 'multiple times'
    prune.kl_max_spikes: 3
    # Prune when entropy rose over this many consecutive-episode windows; paper: 'entropy consistently increased' (count is ours) [episodes]
    prune.entropy_rise_episodes: 30
    # ---- the 100 Hz loop (trainer, evaluate, pid) --------------------------------------------------
    # SCHED_FIFO of the trainer's threads, as the driver's and the supervisor's (0: normal scheduling;
    # without root or CAP_SYS_NICE a warning). The learner process is spawned before it is applied and
    # keeps normal scheduling, niced (ppo.learner_nice).
    realtime_priority: 40
    # A tick answered later than this after its stamp is a deadline miss on /diagnostics [s]
    answer_deadline_s: 0.01
    # Period of the loop's /diagnostics, steady clock [s]
    diagnostics_period_s: 1.0
    # wait_for_recorder (the bring-up sets it to true): the recorder counts as gone after this long
    # without its /diagnostics heartbeat; the episode in flight is then aborted [s]
    recorder_silence_s: 2.0
    # wait_for_recorder: an ended episode is learned from once the recorder names its bag whole on
    # /diagnostics (at once, as it flushes it at END); not within this long, it is recorded as aborted
    # and one more episode runs. A restarted recorder names the whole bags it finds on disk [s]
    bag_confirm_timeout_s: 30.0
    # The supervisor counts as gone after this long without /safety/status (it publishes every 0.1 s):
    # the episode in flight is aborted, as when safety takes over [s]
    safety_silence_s: 0.5
