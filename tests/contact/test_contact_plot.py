import numpy as np

from predyn.envs.contact import repartition, stability_margins, support_region, zmp
from predyn.envs.contact.plot import ContactFrame, plot_frames, plot_support_region
from predyn.envs.contact.walking_data import walking_double_support


def test_plot_frames_and_region_write_pngs(tmp_path):
    data = walking_double_support()
    frames = []
    for k in range(1, 7):
        areas = list(data.foot_areas(k))
        res = repartition(data.ige_zmp[k], data.zmp[k], areas)
        margins = stability_margins(data.ige_zmp[k], data.zmp[k], areas)
        frames.append(ContactFrame(areas, res.wrenches, data.zmp[k], margins))
    out = plot_frames(frames, tmp_path / "walking.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    region = support_region(list(data.foot_areas(3)), data.ige_zmp[3, :3], n_directions=16)
    out2 = plot_support_region(list(data.foot_areas(3)), region.polygon, tmp_path / "region.png")
    assert out2.read_bytes()[:4] == b"\x89PNG"
    assert np.isfinite(zmp(data.ige_zmp[3], data.zmp[3], [data.foot_areas(3)[0]])).all()
