"""The live service behind `stemflex run`: the loop, the control socket, plot commands and plan,
sd_notify, health."""
