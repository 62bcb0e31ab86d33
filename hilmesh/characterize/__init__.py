"""Characterising hardware from its own measurements, and predicting HIL fidelity from pi-groups.

- `profile`: the FreedomCar 50 Wh power-assist profile of thesis Table 5-1, scaled to one unit;
- `measurement`: the t,I,V log and its CSV form;
- `fit`: the dynamic-current regression of thesis Eqs. 5.3-5.5 (erratum 13) for the 1-RC battery
  (and the linear one of Eq. 4.2 for an ultracapacitor);
- `ratingfile`: a fitted unit written as a rating TOML that `hilmesh scale` reads;
- `measure`: the profile run on a unit, kept inside its voltage window; `stationrun` does it on a
  station over the mesh;
- `simulate`, `similar` and `predict`: how far an HIL run of any component kind strays from the
  prototype when the characteristic groups differ or the hardware's window clips (`window`), and
  which cause is to blame (the question thesis Sec. 6.3 leaves); `signals` holds the statistics
  of one output, `report` the JSON and text forms, `runs` the set-up from names;
- `thesis`: the thesis's chapter 2-4 simulation cases, rerun beside its numbers.
"""
