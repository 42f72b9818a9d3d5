"""observations.csv: DESIGN.md's columns, and the method and standard error beyond them."""

import numpy as np
import pytest

from detect.observations import (
    COLUMNS,
    EXTRA_COLUMNS,
    Observations,
    ObservationsFormatError,
    observations_from_csv_text,
)


def _obs(sigma_px=None) -> Observations:
    return Observations(
        ("IMG_0.jpg", "IMG_1.jpg"), np.array([0, 1, 1]), np.array([0, 1, 3]),
        np.array([2, 0, 6]), np.array([0, 3, 1]),
        np.array([[10.25, 20.5], [3000.125, 1.0625], [7.0, 8.0]]), np.array([0.9, 0.5, 1.0]),
        np.array(["predicted", "hough", "manual"]), sigma_px,
    )  # fmt: skip


def test_sigma_px_round_trips_and_is_empty_where_unknown():
    sigma = np.array([0.0583, 0.41871, np.nan])
    text = _obs(sigma).to_csv()
    header = text.splitlines()[0].split(",")
    assert header == [*COLUMNS, *EXTRA_COLUMNS]
    assert text.splitlines()[3].endswith(",manual,")
    back = observations_from_csv_text(text)
    np.testing.assert_array_equal(back.sigma_px[:2], sigma[:2])
    assert np.isnan(back.sigma_px[2])
    np.testing.assert_array_equal(back.uv_px, _obs().uv_px)
    # A record built without standard errors has none; subsets and joins carry them.
    assert np.isnan(_obs().sigma_px).all() and len(_obs().sigma_px) == 3
    joined = Observations.concatenate([_obs(sigma).subset([0, 1]), _obs().subset([2])])
    np.testing.assert_array_equal(joined.sigma_px[:2], sigma[:2])
    assert np.isnan(joined.sigma_px[2])


def test_a_file_without_sigma_px_reads_as_unknown():
    text = "image,row,col,corner,u,v,confidence\nA.jpg,0,1,2,10.5,11.5,0.75\n"
    obs = observations_from_csv_text(text)
    assert len(obs) == 1 and np.isnan(obs.sigma_px[0]) and obs.confidence[0] == 0.75


@pytest.mark.parametrize("value", ["0", "-0.2", "inf"])
def test_a_sigma_px_not_positive_is_refused_naming_the_line(value):
    text = f"image,row,col,corner,u,v,confidence,method,sigma_px\nA.jpg,0,1,2,1,1,0.5,x,{value}\n"
    with pytest.raises(ObservationsFormatError, match=r"obs\.csv: line 2: sigma_px"):
        observations_from_csv_text(text, "obs.csv")


@pytest.mark.parametrize("value", ["1.5", "-0.1", "nan"])
def test_a_confidence_outside_0_1_is_refused_naming_the_line(value):
    text = f"image,row,col,corner,u,v,confidence\nA.jpg,0,1,2,1,1,{value}\n"
    with pytest.raises(ObservationsFormatError, match=r"obs\.csv: line 2: confidence"):
        observations_from_csv_text(text, "obs.csv")
