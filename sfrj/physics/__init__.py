"""The physics half of the core: the quasi-static 1-D SFRJ plant, pure JAX (docs/physics.md).

Stations (paper): 0 freestream, 2 combustor entrance, 3 fuel port, 4 aft-mixing end, e exit.

==================  ========================================================================
module              what it holds
==================  ========================================================================
``atmosphere``      US76 freestream (T_0, p_0, rho_0, a_0) and total conditions
``gasdyn``          isentropic relations, the subsonic Mach inversion (warm Newton)
``inlet``           conical-shock inlet with the movable cowl: capture, recovery pi_2(r_0)
``grain``           the regression law rdot(G_a, p_4, T_t2) and the fuel flow
``combustor``       the choked throat and station-4 closure
``nozzle``          exit velocity and thrust
``params``          geometry, constants, :class:`PlantParams`, :class:`PlantConfig`
``equilibrium``     the chemistry protocol the plant calls (``lookup(phi_G, T_2, p_4)``)
``plant``           :func:`plant.solve`, one operating point per call (jit/vmap-able)
==================  ========================================================================

Nothing here imports Cantera, pandas or the campaign layer: the equilibrium model is passed in.
"""
