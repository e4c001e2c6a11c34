"""CAN benches on python-can's virtual bus, with the emulator and sniffers in this process: these
wait on the real clock (receive timeouts, transmit periods, safe-stop ramps). The pure CAN tests
(golden frames, profiles, ramps on a simulated clock) are in tests/unit/."""
