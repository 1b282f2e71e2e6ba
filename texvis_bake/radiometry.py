"""Every conversion from file light units to the solver's quantities, in one place.

The solver works with, per RGB channel:

* emitted **exitance** M (W/m^2) of a Lambertian surface: M = pi * L, L its radiance;
* directional sources as the **irradiance on a surface facing them** E_perp (W/m^2).

UsdLux (following the OpenUSD UsdLux quantities clarification): a light's radiance is
``L = intensity * 2**exposure * color`` (times the blackbody colour when enabled, times the
``diffuse`` multiplier since every response here is diffuse). With ``normalize`` on, area lights
divide L by their world-space surface area and a DistantLight divides by
``sizeFactor = pi * sin^2(theta_max)`` with theta_max half its angular diameter, so that its
``intensity`` is then the illuminance on a facing surface. A DistantLight of radiance L subtends
a cone whose projected solid angle is ``pi * sin^2(theta_max)``, hence
``E_perp = L * pi * sin^2(theta_max)`` (for angle 0 the light is parallel and E_perp = L).

glTF: ``emissiveFactor * KHR_materials_emissive_strength`` is emitted radiance (nits);
KHR_lights_punctual ``directional`` intensity is illuminance (lux) on a facing surface,
``point`` intensity is luminous intensity (candela): a sphere of radius r with radiance
I / (pi r^2) has that intensity.

Photometric and radiometric units are used interchangeably (1 nit ~ 1 W m^-2 sr^-1 per channel):
the RGB values are the renderer's integrated radiance, as in UsdLux.
"""
from __future__ import annotations

import math

import numpy as np

# Rec. 709 / sRGB luminance weights of linear RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def light_radiance(intensity: float, exposure: float, color, *, diffuse: float = 1.0,
                   temperature_rgb=None) -> np.ndarray:
    """UsdLux base radiance (3,) before normalisation: intensity * 2^exposure * color."""
    rgb = np.asarray(color, dtype=np.float64).reshape(3) * float(intensity) * 2.0 ** float(exposure)
    if temperature_rgb is not None:
        rgb = rgb * np.asarray(temperature_rgb, dtype=np.float64).reshape(3)
    return rgb * float(diffuse)


def area_light_exitance(radiance, *, normalize: bool, world_area_m2: float) -> np.ndarray:
    """Exitance (3,) W/m^2 of an area light (Rect, Disk, Sphere, Cylinder, mesh light)."""
    L = np.asarray(radiance, dtype=np.float64)
    if normalize:
        L = L / float(world_area_m2)
    return math.pi * L


def distant_light_size_factor(angle_deg: float) -> float:
    """UsdLux sizeFactor of a normalised DistantLight of angular diameter ``angle_deg``."""
    theta = min(max(math.radians(angle_deg) / 2.0, 0.0), math.pi)
    if theta == 0.0:
        return 1.0
    if theta <= math.pi / 2:
        return math.sin(theta) ** 2 * math.pi
    return (2.0 - math.sin(theta) ** 2) * math.pi


def distant_light_irradiance(radiance, *, normalize: bool, angle_deg: float) -> np.ndarray:
    """Irradiance (3,) W/m^2 on a surface facing a DistantLight of base radiance ``radiance``."""
    L = np.asarray(radiance, dtype=np.float64)
    size = distant_light_size_factor(angle_deg)
    if normalize:
        L = L / size
    # The projected solid angle of the source cone is the same size factor (1 for angle 0).
    return L * size


def exitance_from_radiance(radiance) -> np.ndarray:
    """Lambertian exitance M = pi * L (3,) W/m^2."""
    return math.pi * np.asarray(radiance, dtype=np.float64)


def radiance_from_exitance(exitance) -> np.ndarray:
    """The inverse: L = M / pi (what writers store as emissive colour)."""
    return np.asarray(exitance, dtype=np.float64) / math.pi


def point_light_sphere_exitance(intensity_cd, radius_m: float) -> np.ndarray:
    """Exitance of a small sphere standing in for a point light of intensity ``intensity_cd``.

    A Lambertian sphere of radius r and radiance L has intensity L * pi r^2 in every direction.
    """
    L = np.asarray(intensity_cd, dtype=np.float64) / (math.pi * radius_m ** 2)
    return math.pi * L
