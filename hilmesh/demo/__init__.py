"""The chapter-5 battery experiment as `hilmesh demo`: the runs (`chapter5`) and what is set
beside their errors (`compare`)."""
