"""Acceptance tests of the control core (issue 2). Map of the acceptance points:

1, 9  test_qp_optimality.py    database hits == quadprog (families, degenerate, duplicate rows,
                               repair, facade loop, skid-steer), intermediate == soft QP
2     test_tube.py             tightening, LQR/DARE, error-dynamics stability, belief MC,
                               fast propagator == recursion; test_condensed.py (eqs. 11-12)
3     test_chance_constraints.py  Monte Carlo violation frequencies (closed loop, open-loop
                               tube, Kalman-filtered loop)
4     test_initial_mean.py     eq. 19 (clip, polytope projection, recovery, nominal-set tests)
5     test_database_bookkeeping.py  eviction, importance, dependence, time shift, files
6     test_step_bad_inputs.py  bad-input statuses, garbage (hypothesis), settings validation
7     test_baselines.py        epc / rmpc / fixed-bound / reactive, solve modes
8     test_discretize.py       ZOH, RK4 Jacobians, Discretizer.version
      test_facade_details.py   correction, reference padding, non-box inputs, reported bounds,
                               tube variants (paper / monotone / anchored default)
      test_constraints.py      Polytope construction, box recognition

Independent references live in _ctl.py; bugs found are in BUGS.md.
"""
