"""Export of trained policies for the study simulator: single-file ONNX models and map arrays (docs/EXPORT.md)."""

from hmars_rl.export.onnx_export import (SCHEMA_VERSION, export_checkpoint, export_map, export_team, manifest_schema,
                                         map_arrays, read_manifest, read_model_metadata, validate_manifest)
from hmars_rl.export.onnx_team import ExportedTeam, load_exported_team

__all__ = ["SCHEMA_VERSION", "ExportedTeam", "export_checkpoint", "export_map", "export_team", "load_exported_team",
           "manifest_schema", "map_arrays", "read_manifest", "read_model_metadata", "validate_manifest"]
