# Hyperparameters of fdigym's RL entries, in the style of RL Baselines3 Zoo's files: one entry
# per agent with its algorithm, env and policy, then the fields of
# fdigym.agents.rl.RLSettings it sets (the others keep their defaults there). n_envs and
# n_timesteps are the Zoo's names of num_envs and timesteps (decisions, each action_repeat
# engine samples). `fdigym train rl --config THIS_FILE --entry NAME` trains entry NAME; a copy
# of this file is a starting point for agents of your own.

# MaskablePPO cloned from mlp-glr's stopping rule, fine-tuned on the Bayes-risk reward with a
# small step (3e-5, KL target 0.01: at 1e-4 without the critic's warm-up, on the innovations
# and cloned from mlp-innov, validation balanced accuracy fell from 0.981 to 0.929 in 600k
# decisions), reading mlp-glr's log-odds behind its shield. The shield asks the isolation
# margin (ln 100) only outside the teacher's envelope (validation 0.976 against 0.971 behind
# it everywhere): at margin 0 everywhere, 2 of 100 fault-free shift-like development engines
# (open loop, twice the noise, OP 1-3, standard/train seeds 1,900,000 up) false-alarmed, none
# at ln 100. Tried and not kept: glr-bank's rule as the shield (the leader's persisted GLR
# statistic 2 ln 100 above every rival's): standard/test 0.985 (score 0.896), but shift 0.881
# with 5 of 171 fault-free false alarms.
ppo:
  algo: ppo
  env: fdigym/GE21-v0
  policy: MlpPolicy
  observations: glr
  warm_start: mlp-glr
  shield: true
  shield_margin: 0.0
  shield_margin_off_envelope: 4.605170185988092  # ln 100, the classifiers' isolation margin

# DQN from scratch (no imitation) on mlp-glr's log-odds behind the margin everywhere (0.970
# against 0.957 at margin 0; 8 of the 100 fault-free development engines above false-alarmed
# at margin 0), bootstrapping from a target network updated every 10k transitions. On the
# innovations it reached validation balanced accuracy 0.674 in 3 M decisions, on the log-odds
# 0.957; 1.5 M decisions (validation 0.971, 410 s) did as well as 3 M (0.970, 774 s: over the
# 10 minutes of a shipped model's budget).
dqn:
  algo: dqn
  env: fdigym/GE21-v0
  policy: MlpPolicy
  observations: glr
  warm_start: mlp-glr
  shield: true
  shield_margin: 4.605170185988092  # ln 100
  critic_warm_up: 0
  n_timesteps: !!float 1.5e6
  learning_rate: !!float 1e-4
  buffer_size: 1000000
  learning_starts: 50000

# MaskablePPO from scratch: no teacher, no shield, no imitation; the env's innovations
# observation, one decision per 5 samples, declarations masked during the start-up reference.
# Trained with declarations that do not end the episode (declaration_rewards: +1 for the failed
# component, -1 for another, -10 before any fault), so that every decision's declaration is
# judged rather than one per episode, undiscounted over nothing (gamma 0: a declaration no
# longer changes what comes after it), from SB3's uniform initial policy. Deployed, the first
# declaration ends the episode, and it needs the policy's log-odds of it against watching above
# the false-alarm specification's level at 10 decisions in a row naming the same component.
# Chosen on validation episodes of standard/train seeds (balanced accuracy): with declarations
# ending the episode 0.57 in 3.6 M decisions (a watching initial prior of 0.05; from the
# uniform policy every episode a false alarm); open declarations 0.78 in 0.2 M, 0.83-0.84 at
# 0.45-1.05 M (entropy 0.003 or 0.01), at persistence 1; persistence 10 / 15 on the entropy
# 0.01 policy 0.904 / 0.901 (0.836 at 1). A false alarm of -100 instead of -10: the policy
# stopped declaring within 100k decisions and never started again.
ppo-scratch:
  algo: ppo
  env: fdigym/GE21-v0
  policy: MlpPolicy
  observations: innovations
  warm_start: null
  shield: false
  false_alarm_calibration: true  # the false-alarm specification, as every entry's
  persistence: 10
  declaration_rewards: [1.0, -1.0, -10.0]
  declare_prior: null
  gamma: 0.0
  critic_warm_up: 0
  n_timesteps: !!float 1.2e6
  learning_rate: !!float 3e-4
  ent_coef: 0.01
  n_epochs: 10
  clip_range: 0.2
  target_kl: null
  curve_points: 8
