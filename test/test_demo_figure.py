"""The main job's figure (``out/demo.png``) keeps every title, label and legend inside the
picture (its right-hand titles once ran off the edge); drawn from a synthetic result, no
stack needed."""

from __future__ import annotations

import numpy as np

from tendon_arm_ros.apps.demo import DemoResult, JobResult, plot
from tendon_arm_ros.model.task_paths import paper_line, reachable_helix


def _job(name: str, targets: np.ndarray) -> JobResult:
    n = len(targets)
    return JobResult(name=name, targets=targets, planned=targets + 0.001,
                     times=np.linspace(0.0, 11.0, n), measured=targets + 0.0012,
                     measured_track=targets + 0.0011, reach_residual=np.zeros(n),
                     final_error_m=2e-4, path_deviation=np.full(n, 7e-4), fk_track=targets)


def test_every_text_of_the_demo_figure_is_inside_it(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    saved: list[Figure] = []
    save = Figure.savefig

    def keep(fig, *args, **kwargs):
        out = save(fig, *args, **kwargs)
        saved.append(fig)
        return out

    monkeypatch.setattr(Figure, "savefig", keep)
    result = DemoResult(jobs=[_job("line", paper_line(150)), _job("helix",
                                                                  reachable_helix(150))])
    png = plot(result, tmp_path / "demo.png")
    assert png.is_file()
    (fig,) = saved
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)  # plot() closed its window: draw it again as it is
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    texts = [t for ax in fig.axes for t in (ax.title, ax.xaxis.label, ax.yaxis.label)]
    texts += [t for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert len([t for t in texts if t.get_text()]) >= 4 * 3
    outside = []
    for t in texts:
        if not t.get_text():
            continue
        b = t.get_window_extent(renderer)
        if b.x0 < box.x0 or b.x1 > box.x1 or b.y0 < box.y0 or b.y1 > box.y1:
            outside.append((t.get_text(), round(b.x0), round(b.x1), round(b.y0), round(b.y1),
                            box.x1, box.y1))
    assert not outside, outside
