"""Right-hand sides, nondimensional (lengths in ``r1``, time ``tau``, density over ``rho1``).

:mod:`.exact`: the equations (1.5)-(1.8), (3.1) in osculating elements; :mod:`.averaged`: their
numerical average over a revolution; :mod:`.laplace`: the asymptotic averages (1.16)-(1.19),
(2.2)-(2.4), (3.2); :mod:`.attitude`: motion about the centre of mass, (4.1)-(4.14).
"""
