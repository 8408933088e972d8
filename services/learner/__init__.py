"""Learning to improve (thesis ch. 4): MINT-RL, its tasks, simulated humans, the service.

- :mod:`.mintrl` -- the pure learner (Alg. 2-6, eq. 4.1-4.9), ``N`` learners in lockstep.
- :mod:`.tasks` -- the cocktail kitchen and weight sorting of section 4.3 as tables.
- :mod:`.choices` -- gamma and every other choice the thesis leaves open, with reasons.
- :mod:`.oracles` -- simulated humans; :mod:`.evaluation` -- learning curves, R6-R9.
- :mod:`.session` -- one live learner stepped phase by phase; :mod:`.store` -- persistence.
- :mod:`.service` -- the bus wiring (``kobo learner``); :mod:`.motions` -- sim commands.
- :mod:`.console` -- the web teacher console (``kobo teach``); :mod:`.cli` -- commands.
"""
