"""Human in the loop: the teleop window, background learning, and recording sessions.

`reil teleop` and `reil record` are thin CLI layers over `Session` (`reil.teleop.session`);
the window, its HUD, video recording and screenshots are `reil.teleop.window`; devices and the
human supervisor live in `reil.supervisors.human`, datasets in `reil.data.dataset`.
"""
