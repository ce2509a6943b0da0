"""Bridge from any prs3 policy to the real robot's cards (PCI-1720 DAC, PCL-833 encoder counters).

The card drivers, their register-level emulator and the 10 ms real-time loop land with the issue
that builds them; they reuse :mod:`prs3_env.sensors` (encoder and DAC models) unchanged.
"""
