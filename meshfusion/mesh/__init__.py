"""Mesh cleanup, error-bounded simplification, export and quality metrics (no torch).

io: load_mesh, export_mesh, write_report, check_writable, MeshInputError
pipeline: clean_mesh -> CleanResult
quality: quality_report, hausdorff, chamfer_l1
"""
