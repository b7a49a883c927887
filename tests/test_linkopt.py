"""Link-length optimization (minimize the period-mean S_sum, eq. 7) and the N-link study."""

import numpy as np
import pytest

from fishdrake.kinematics import discretize, period_times
from fishdrake.linkopt import InfeasibleDesign, link_count_study, mean_s_sum, optimize_link_lengths
from fishdrake.species import get_species
from fishdrake.tail_design import MIN_LINK_LENGTH_M, TAIL_LENGTH_M

SAMPLES = 16  # per period: enough to rank designs, small enough to keep the suite fast


@pytest.fixture(scope="module")
def small_minimum_studies():
    """N = 1…5 with a 5 mm minimum, for a carangiform (follow) and an anguilliform (pinned) wave."""
    studies = {}
    for name, base in (("trevally", "follow"), ("butterfish", "pinned")):
        wave = get_species(name).wave
        studies[name, base] = (wave, link_count_study(wave, range(1, 6), 0.005, SAMPLES, base, name))
    return studies


@pytest.mark.parametrize("key", [("trevally", "follow"), ("butterfish", "pinned")])
def test_optimized_s_sum_does_not_increase_with_the_number_of_links(small_minimum_studies, key):
    wave, rows = small_minimum_studies[key]
    base = key[1]
    # Recompute each optimum's cost independently of what the optimizer reported.
    costs = [mean_s_sum(wave, row.optimum.lengths_m, SAMPLES, base) for row in rows]
    np.testing.assert_allclose(costs, [row.optimum.mean_s_sum_m2 for row in rows], rtol=1e-9)
    assert all(later <= earlier * (1 + 1e-9) for earlier, later in zip(costs, costs[1:])), costs
    assert costs[-1] < 0.2 * costs[0]  # and more links do help a lot


@pytest.mark.parametrize("key", [("trevally", "follow"), ("butterfish", "pinned")])
def test_equal_lengths_are_never_better_than_the_optimum(small_minimum_studies, key):
    wave, rows = small_minimum_studies[key]
    for row in rows:
        n = row.num_links
        equal = mean_s_sum(wave, np.full(n, wave.tail_length_m / n), SAMPLES, key[1])
        assert row.optimum.mean_s_sum_m2 <= equal * (1 + 1e-12)
        assert row.optimum.equal_s_sum_m2 == pytest.approx(equal, rel=1e-12)


@pytest.mark.parametrize("key", [("trevally", "follow"), ("butterfish", "pinned")])
def test_optima_satisfy_the_constraints(small_minimum_studies, key):
    wave, rows = small_minimum_studies[key]
    for row in rows:
        lengths = row.optimum.lengths_m
        assert lengths.size == row.num_links
        assert lengths.sum() == pytest.approx(wave.tail_length_m, rel=1e-9)
        assert np.all(lengths >= 0.005 * (1 - 1e-9))
        np.testing.assert_allclose(row.optimum.ratios.sum(), 1.0)
    if key[1] == "pinned":
        # A pinned first link has to reach the wave from the rig's axis at every instant.
        reach = np.max(np.abs(wave.h(wave.tail_start_m, period_times(wave, SAMPLES))))
        assert all(row.optimum.lengths_m[0] >= reach for row in rows)


def test_three_link_trevally_optimum_tapers_like_the_thesis_tables():
    wave = get_species("trevally").wave
    optimum = optimize_link_lengths(wave, 3, samples=SAMPLES, species_name="trevally")
    lengths = optimum.lengths_m
    # Tables 3.1 and 4.1 both taper from the base to the tip (13.5 > 9.72 > 8.77 cm).
    assert lengths[0] > lengths[1] > lengths[2] >= MIN_LINK_LENGTH_M
    assert optimum.mean_s_sum_m2 <= mean_s_sum(wave, [0.10752, 0.07756, 0.06746], SAMPLES) * (1 + 1e-12)
    # The optimum is a minimum: nudging length between neighbouring links never helps.
    for i in range(2):
        for step in (-2e-3, 2e-3):
            nudged = lengths.copy()
            nudged[i] += step
            nudged[i + 1] -= step
            assert mean_s_sum(wave, nudged, SAMPLES) >= optimum.mean_s_sum_m2 * (1 - 1e-6)


def test_six_xm430_links_do_not_fit_the_tail_and_the_study_says_so():
    wave = get_species("trevally").wave
    assert 6 * MIN_LINK_LENGTH_M > TAIL_LENGTH_M > 5 * MIN_LINK_LENGTH_M
    rows = link_count_study(wave, [4, 6], MIN_LINK_LENGTH_M, samples=8)
    four, six = rows
    assert four.optimum is not None and np.all(four.optimum.lengths_m >= MIN_LINK_LENGTH_M * (1 - 1e-12))
    assert six.num_links == 6 and six.optimum is None
    assert "6 links of at least 46.5 mm need 279.0 mm but the tail is 252.5 mm long" in six.infeasible_reason
    assert "at most 5 links fit" in six.infeasible_reason
    with pytest.raises(InfeasibleDesign, match=r"6 links of at least 46\.5 mm"):
        optimize_link_lengths(wave, 6)
    assert issubclass(InfeasibleDesign, ValueError)


def test_the_study_reports_progress_once_per_row():
    class Counter:
        count = 0

        def update(self, n):
            self.count += n

    counter = Counter()
    link_count_study(get_species("boxfish").wave, [1, 6], progress=counter, samples=8)
    assert counter.count == 2


def test_the_one_link_optimum_is_the_whole_tail():
    wave = get_species("trevally").wave
    optimum = optimize_link_lengths(wave, 1, samples=SAMPLES)
    np.testing.assert_allclose(optimum.lengths_m, [wave.tail_length_m])
    chain = discretize(wave, optimum.lengths_m, period_times(wave, SAMPLES))
    assert optimum.mean_s_sum_m2 == pytest.approx(chain.mean_s_sum, rel=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    (dict(num_links=0), r"num_links must be an integer ≥ 1, got 0"),
    (dict(num_links=2.5), r"num_links must be an integer ≥ 1, got 2\.5"),
    (dict(num_links=3, total_length_m=0.3), r"total_length_m = 300\.00 mm exceeds the tail's 252\.54 mm"),
    (dict(num_links=3, total_length_m=-0.1), r"total_length_m must be finite and > 0, got -0\.1"),
    (dict(num_links=3, min_link_length_m=-0.001), r"min_link_length_m must be finite and ≥ 0, got -0\.001"),
    (dict(num_links=3, min_link_length_m=np.nan), r"min_link_length_m must be finite and ≥ 0, got nan"),
])
def test_bad_optimization_input_names_the_value(kwargs, message):
    with pytest.raises(ValueError, match=message):
        optimize_link_lengths(get_species("trevally").wave, **kwargs)


def test_a_chain_that_matches_its_wave_stops_there():
    # The boxfish's rigid front: three pinned links can lie on its wave (S_sum ≥ 0, so nothing
    # does better); the starts stop at the match instead of iterating at |h − g|'s kink
    # (200 SLSQP iterations, 2,804 evaluations, before).
    from fishdrake.linkopt import MATCHED_S_SUM_MM2
    from fishdrake.species import get_species

    result = optimize_link_lengths(get_species("boxfish").wave, 3, None, 0.0465, 32, "pinned", "boxfish")
    assert result.mean_s_sum_m2 * 1e6 <= MATCHED_S_SUM_MM2
    assert result.lengths_m.sum() == pytest.approx(get_species("boxfish").wave.tail_length_m, rel=1e-9)
    assert result.evaluations < 400
