import numpy as np
import scipy.sparse as sp

from swarm.plan.cost import CostWeights, candidate_costs, voxel_weights


def test_cost_of_one_beam_by_hand():
    # beam crosses voxels 0, 1, 3 of a 4-voxel state
    inc = sp.csr_matrix(np.array([[1, 1, 0, 1]], float))
    est = np.array([0.0, 1.0, 5.0, 0.5])
    cross = np.array([2.0, 0.0, 7.0, 1.0])
    w = CostWeights(c=3000, d=0.2, m=2)
    k = candidate_costs(inc, None, np.array([3.0]), np.array([10.0]),
                        voxel_weights(w, est, cross), w.d)
    hand = (3000 / 1 + 3000 / 2 + 3000 / 1.5) / 3 + 0.2 * 10 + (2 * 2 + 2 * 0 + 2 * 1) / 3
    assert abs(k[0] - hand) < 1e-9


def test_cost_of_a_pattern_sums_over_all_its_beams():
    # two beams of one pattern: beam A crosses 0,1; beam B crosses 1,2 (voxel 1 twice)
    inc = sp.csr_matrix(np.array([[1, 1, 0], [0, 1, 1]], float))
    groups = sp.csr_matrix(np.array([[1, 1]], float))
    est = np.array([1.0, 0.0, 3.0])
    cross = np.array([0.0, 4.0, 1.0])
    var = np.array([0.5, 1.0, 3.0])
    w = CostWeights(c=10, d=1, m=3, v=4)
    k = candidate_costs(inc, groups, np.array([4.0]), np.array([2.5]),
                        voxel_weights(w, est, cross, var), w.d)
    c_part = (10 / 2 + 10 / 1 + 10 / 1 + 10 / 4) / 4
    m_part = (0 + 12 + 12 + 3) / 4
    v_part = (4 / 1.5 + 4 / 2 + 4 / 2 + 4 / 4) / 4
    assert abs(k[0] - (c_part + 1 * 2.5 + m_part + v_part)) < 1e-9


def test_negative_estimates_are_clipped_in_the_exploitation_term():
    w = CostWeights(c=1, d=0, m=0)
    assert voxel_weights(w, np.array([-0.5]), np.array([0.0]))[0] == 1.0
