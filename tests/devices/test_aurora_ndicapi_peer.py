"""A public NDI client (PyPI ``ndicapi``, module ``ndicapy``) talks to the emulator over a pty.

ndicapi cannot go into the project venv, so this runs it from a separate venv
(``/work/venv_ndi``, or ``$NDICAPI_PYTHON``) and skips when there is none.
"""
import json
import os
import subprocess

import pytest

PY = os.environ.get("NDICAPI_PYTHON", "/work/venv_ndi/bin/python")

CLIENT = r"""
import json, sys
from ndicapy import *
port = sys.argv[1]
out = {"probe": ndiProbe(port)}
d = ndiOpen(port)
for c in ["INIT:", "COMM:50000", "PHSR:02"]:
    out[c] = [ndiCommand(d, c), ndiGetError(d)]
h = ndiGetPHSRHandle(d, 0)
for c in ["PINIT:%02X" % h, "PENA:%02XD" % h, "TSTART:"]:
    out[c[:5]] = [ndiCommand(d, c), ndiGetError(d)]
ndiCommand(d, "TX:0801")
out["tx"] = [ndiGetError(d), list(ndiGetTXTransform(d, bytes([h]))), ndiGetTXFrame(d, bytes([h]))]
ndiCommand(d, "BX:0801")
out["bx"] = [ndiGetError(d), list(ndiGetBXTransform(d, bytes([h]))), ndiGetBXFrame(d, bytes([h]))]
out["TSTOP"] = [ndiCommand(d, "TSTOP:"), ndiGetError(d)]
ndiCommand(d, "COMM:00000")
ndiClose(d)
print(json.dumps(out))
"""


@pytest.mark.skipif(not os.path.exists(PY), reason=f"no venv with ndicapi at {PY}")
def test_ndicapi_client_tracks_with_the_emulator(aurora_pty):
    emu, srv = aurora_pty(tools=1, pose_source=lambda t: [((0.0123, -0.0456, -0.15), (0, 0, 1, 0), "ok")])
    r = subprocess.run([PY, "-c", CLIENT, srv.port], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["probe"] == 0  # NDI_OKAY
    for key in ("INIT:", "COMM:50000", "PINIT", "PENA:", "TSTAR", "TSTOP"):
        assert out[key] == ["OKAY", 0], key
    for kind in ("tx", "bx"):
        err, xf, frame = out[kind]
        assert err == 0
        assert xf[:4] == pytest.approx([0, 0, 1, 0])
        assert xf[4:7] == pytest.approx([12.3, -45.6, -150.0], abs=1e-3)  # mm, as NDI reports
        assert frame > 0
    assert emu.mode == "setup" and emu.baud == 9600
