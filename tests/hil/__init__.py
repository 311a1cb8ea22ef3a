"""The HIL tier: tests on a real SocketCAN vcan0, run by ``rda hil`` (``make hil``)."""
