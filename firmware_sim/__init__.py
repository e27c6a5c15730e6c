"""The simulated headset MCU around runtime/: cycle clock, profiles, scheduler, tasks,
ISR ring buffer, flash with power loss, response-time analysis, trace and timing report.

Never imports torch, can or serial. The entry point is :func:`simulate`
(:mod:`pluto.firmware_sim.simulate`).
"""
