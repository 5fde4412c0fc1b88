"""Validation of a written USD asset or forest: every UsdValidation error in each ``lod`` variant,
unresolved dependencies, a missing defaultPrim."""
from __future__ import annotations

from pathlib import Path

from pxr import Sdf, Usd, UsdUtils, UsdValidation


def validate_asset(path: str | Path) -> list[str]:
    """Problems of a USD file: every UsdValidation error (in each ``lod`` variant when the file
    has that variant set), unresolved dependencies, missing defaultPrim. [] means clean."""
    path = Path(path)
    problems: list[str] = []
    if not path.is_file():
        return [f"{path}: file not found"]
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        return [f"{path}: cannot open ({str(exc).strip().splitlines()[-1]})"]
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    default = stage.GetDefaultPrim()
    if not default:
        problems.append(f"{path}: no defaultPrim")
    variants = [None]
    if default and default.GetVariantSets().HasVariantSet("lod"):
        variants = default.GetVariantSets().GetVariantSet("lod").GetVariantNames()
    for variant in variants:
        if variant is not None:
            session = Sdf.Layer.CreateAnonymous(".usda")
            stage = Usd.Stage.Open(Sdf.Layer.FindOrOpen(str(path)), session)
            with Usd.EditContext(stage, session):
                stage.GetDefaultPrim().GetVariantSets().GetVariantSet("lod").SetVariantSelection(variant)
        for err in ctx.Validate(stage):
            if err.GetType() == UsdValidation.ValidationErrorType.Error:
                where = f" [lod={variant}]" if variant else ""
                problems.append(f"{err.GetIdentifier()}{where}: {err.GetMessage()}")
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(path)))
    for u in unresolved:
        problems.append(f"{path}: unresolved dependency {u}")
    for a in assets:
        if not Path(a).is_file():
            problems.append(f"{path}: missing file {a}")
    return problems
