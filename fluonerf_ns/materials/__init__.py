"""Materials: bispectral (fluorescent) and reflective spectra on the project grid."""

from fluonerf_ns.materials.bispectral import (
    BFCData,
    BispectralFormatError,
    BispectralMaterial,
    dye_from_csv,
    dye_material,
    gaussian,
    gaussian_fluorophore,
    material_from_bfc,
    read_bfc,
    read_fluorophore_csv,
    reflective_material,
)
from fluonerf_ns.materials.reflectance import (
    checker_material,
    colour_checker_names,
    colour_checker_reflectance,
    munsell_material,
    munsell_reflectance,
)

__all__ = [
    "BFCData",
    "BispectralFormatError",
    "BispectralMaterial",
    "checker_material",
    "colour_checker_names",
    "colour_checker_reflectance",
    "dye_from_csv",
    "dye_material",
    "gaussian",
    "gaussian_fluorophore",
    "material_from_bfc",
    "munsell_material",
    "munsell_reflectance",
    "read_bfc",
    "read_fluorophore_csv",
    "reflective_material",
]
