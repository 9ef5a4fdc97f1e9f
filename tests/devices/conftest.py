"""Fixtures for the Aurora tests: an emulator served on a real pseudo-terminal."""
import pytest

from catheter_drake.devices.aurora.emulator import AuroraEmulator, PtyServer


@pytest.fixture
def aurora_pty():
    """Factory: ``make(**emulator_kwargs) -> (emulator, server)``; servers are stopped afterwards."""
    servers = []

    def make(**kwargs):
        emu = AuroraEmulator(**kwargs)
        srv = PtyServer(emu).start()
        servers.append(srv)
        return emu, srv

    yield make
    for srv in servers:
        srv.stop()
