"""Pictures written one way (dzenv.plumbing.files.save_figure): atomically, and a PNG as a
palette image that keeps what was drawn."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from dzenv.plumbing.files import save_figure, shrink_png  # noqa: E402


def _figure():
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.imshow(np.arange(16).reshape(4, 4) % 5, cmap="tab10", interpolation="nearest")
    ax.set_axis_off()
    return fig


def _full_colour_png(path, dpi=80):
    """A curve drawn the way pictures were written before save_figure: a full-colour PNG."""
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot(np.sin(np.linspace(0, 9, 200)), label="a curve")
    ax.legend()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def test_a_png_is_written_as_a_palette_image_with_the_same_pixels(tmp_path):
    fig = _figure()
    fig.savefig(tmp_path / "full.png", dpi=50)
    save_figure(fig, tmp_path / "palette.png", dpi=50)
    plt.close(fig)
    full = np.asarray(Image.open(tmp_path / "full.png").convert("RGB"))
    with Image.open(tmp_path / "palette.png") as palette:
        assert palette.mode == "P"
        # Fewer colours than the palette holds: nothing is lost.
        assert len(np.unique(full.reshape(-1, 3), axis=0)) <= 256
        assert np.array_equal(np.asarray(palette.convert("RGB")), full)


def test_other_formats_are_written_as_drawn(tmp_path):
    fig = _figure()
    save_figure(fig, tmp_path / "f.svg")
    plt.close(fig)
    assert (tmp_path / "f.svg").read_text().lstrip().startswith("<?xml")


def test_a_failed_drawing_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "f.png"
    path.write_bytes(b"old")
    fig = _figure()
    with pytest.raises(TypeError):
        save_figure(fig, path, no_such_option=1)
    plt.close(fig)
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["f.png"]


def test_shrink_png_rewrites_a_full_colour_png_once(tmp_path):
    path = tmp_path / "curve.png"
    _full_colour_png(path, dpi=100)
    before, after = shrink_png(path)
    assert after < before and Image.open(path).mode == "P"
    assert shrink_png(path) == (after, after)


def test_the_shrink_script_rewrites_a_folder_and_refuses_a_missing_one(tmp_path, capsys):
    from benchmarks.scripts.shrink_pictures import main

    (tmp_path / "sub").mkdir()
    _full_colour_png(tmp_path / "sub" / "a.png")
    assert main([str(tmp_path)]) == 0
    assert Image.open(tmp_path / "sub" / "a.png").mode == "P"
    assert "1 PNGs" in capsys.readouterr().out
    assert main([str(tmp_path / "missing")]) == 2
    assert "missing is not a folder" in capsys.readouterr().err


def test_shrinking_a_finished_cell_s_picture_keeps_the_cell_finished(tmp_path):
    """A cell is finished when its files match its manifest: the shrink updates the entry of
    a picture that matched, and leaves a folder that was already damaged damaged."""
    from benchmarks.folder import folder_problem, write_manifest
    from benchmarks.scripts.shrink_pictures import main

    for name in ("whole", "damaged"):
        cell = tmp_path / "cells" / name
        cell.mkdir(parents=True)
        _full_colour_png(cell / "rules.png")
        (cell / "metrics.json").write_text("{}")
        write_manifest(cell)
    (tmp_path / "cells" / "damaged" / "metrics.json").write_text('{"edited": 1}')
    assert main([str(tmp_path)]) == 0
    assert Image.open(tmp_path / "cells" / "whole" / "rules.png").mode == "P"
    assert folder_problem(tmp_path / "cells" / "whole") is None
    assert "metrics.json" in folder_problem(tmp_path / "cells" / "damaged")


def test_a_picture_that_no_longer_matched_its_manifest_is_not_blessed(tmp_path):
    from benchmarks.folder import folder_problem, rewrite_listed_file, write_manifest

    _full_colour_png(tmp_path / "rules.png")
    write_manifest(tmp_path)
    with open(tmp_path / "rules.png", "ab") as fh:  # changed after the folder was finished
        fh.write(b"\0")
    assert rewrite_listed_file(tmp_path / "rules.png", shrink_png) is False
    assert "rules.png" in folder_problem(tmp_path)
