"""Reading object files: each format module exports a loader table (suffix -> loader), and
planning.files.load collects them (as trimesh's exchange/ does), so no format imports the
dispatcher back.

* meshes.py - OBJ, STL, PLY, OFF, GLB/GLTF, and what every format shares (file checks, digests)
* robots.py - URDF and MJCF objects
* load.py   - load_object: any supported file by its suffix
"""
