# The four readings of the authors' code that `--authors-code` set before `--profile authors`
# (which sets all seven): the config of the diagnostics rows marked "all four".
exploration_noise_form: mixture
target_noise_form: mixture
twin_critic_init: copy
actor_every_update: true
