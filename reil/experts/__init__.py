"""Simulated experts and the tools around them: the CartPole expert's trainer and checks
(`train_expert`, which drives the interaction loop, so this package sits above
`reil.interaction`) and the take-over oracle with its LQR controller (`recoverability`). The
shipped expert checkpoints stay in `reil/supervisors/experts/`, beside the supervisor that
loads them."""
