"""The demo's contact sheet: one cell per (identity, expression) plus the eyes-closed column."""

import numpy as np
import pytest


@pytest.mark.gl
def test_contact_sheet_layout_and_eyes_closed_column():
    from facegeo.corpus import Corpus
    from facegeo.demo import contact_sheet

    c = Corpus.load()
    size = 64
    sheet = contact_sheet(c, size=size, identities=["id00", "id01"], progress=False)
    cols = len(c.expressions) + 1
    assert sheet.dtype == np.uint8 and sheet.shape[0] >= 2 * size and sheet.shape[1] >= cols * size
    # the last column (lids closed) differs from the first (neutral) around the eyes only
    pad, top = 4, 28
    left = sheet.shape[1] - cols * (size + pad)
    cell = lambda r, k: sheet[top + r * (size + pad): top + r * (size + pad) + size,
                              left + k * (size + pad): left + k * (size + pad) + size].astype(int)
    diff = np.abs(cell(0, cols - 1) - cell(0, 0)).sum(axis=2)
    rows = np.nonzero(diff.max(axis=1) > 60)[0]
    assert len(rows) > 0
    assert rows.min() > size * 0.2 and rows.max() < size * 0.6  # eye band, not mouth or chin


def test_demo_refuses_a_negative_sheet_identity_count(tmp_path, capsys):
    from facegeo.cli import main

    assert main(["demo", "--out", str(tmp_path / "d"), "--sheet-identities", "-1"]) == 2
    assert "--sheet-identities" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
