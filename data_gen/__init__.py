"""The dataset generator (in the checkout, not the wheel): shapes → scenes → normals → reliefs.

Mesh folders or procedural shapes are posed into scenes (scene, shapes), rendered to normal
images with mitsuba 3 (render), compressed into bas-relief height maps (basrelief) and written
as a dataset folder (dataset; make_dataset is its command); procedural height maps (terrain,
textures, height_dataset) need no renderer; pack writes the packed training format.
"""
