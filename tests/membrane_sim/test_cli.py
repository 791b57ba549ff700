"""``waves sim`` smoke test (short run, PNG written)."""

from __future__ import annotations

import numpy as np
import pytest

from control.cli import main
from membrane_sim.cli import travelling_wave


def test_waves_sim_runs_and_writes_png(tmp_path, capsys):
    assert main(["sim", "--duration", "0.2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "real-time factor" in out and "object travel" in out
    assert (tmp_path / "sim_strain.png").stat().st_size > 1000


def test_waves_sim_integrator_flags(tmp_path, capsys):
    assert main(["sim", "--duration", "0.05", "--mass-scaling", "--out", str(tmp_path)]) == 0
    assert "with 1 substeps (mass scaling)" in capsys.readouterr().out
    assert main(["sim", "--duration", "0.05", "--substeps", "3", "--out", str(tmp_path)]) == 0
    assert "with 3 substeps, a bending impulse every 3;" in capsys.readouterr().out
    assert main(["sim", "--duration", "0.05", "--bending-every", "1",
                 "--out", str(tmp_path)]) == 0
    assert "with 2 substeps, a bending impulse every 1;" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="must divide"):
        main(["sim", "--duration", "0.05", "--substeps", "3", "--bending-every", "2",
              "--out", str(tmp_path)])


def test_travelling_wave_shape(geometry):
    tips = travelling_wave(geometry, np.array([0.0, 0.1]), amplitude=0.01, wavelength=0.1)
    assert tips.shape == (2, geometry.n_tips, 3)
    disp = tips - geometry.neutral_tips
    np.testing.assert_allclose(np.linalg.norm(disp[..., [0, 2]], axis=-1), 0.01, rtol=1e-9)
