"""The equivariant learner's two networks (after Zhu et al. 2022), on the cyclic group C_N of image rotations.

- ``PixelNet`` (q1): a U-Net of regular C_N fields over the depth image at half resolution, group-pooled into an
  invariant map: the predicted success of a grasp at each pixel, whatever its angle. Rotating the image by a
  multiple of 360/N degrees rotates the map. With ``harmonics`` (the ablation of the two-stage action, one joint
  map) it gives every pixel its own Q(phi) instead, its harmonics turning as ``AngleNet``'s.
- ``AngleNet`` (q2): regular C_N fields over a crop centred on the chosen pixel, pooled over the crop, then a
  Fourier head: the predicted success of each jaw angle as a continuous function
  Q(phi) = c0 + sum_m (a_m cos 2m phi + b_m sin 2m phi), m = 1..3. The coefficients of harmonic m turn with
  the crop like the C_N irrep of frequency 2m, so rotating the crop by 360/N degrees turns Q by as much.

Why cyclic groups and the e2cnn releases we use (0.2.3): with numpy 2 every dihedral group fails inside e2cnn
(``ndarray.tostring``), and a 1x1 ``R2Conv`` into trivial fields fails with torch 2.x (``masked_fill_``). Both
nets avoid those paths: rotations come from the group, reflections from data augmentation, and invariant
outputs from ``GroupPooling`` followed by ordinary 1x1 convolutions (which keep invariant fields invariant).
For evaluation, ``export()`` turns every e2cnn layer into plain torch convolutions (``EquiPlanner``).
"""

from __future__ import annotations

import itertools
import math
import warnings

import torch
from torch import nn

HARMONICS = 3
"""Harmonics of 2 phi in the angle head's Q(phi)."""
INPUT_SCALE = 20.0
"""Per metre: the networks see depth relief in units of 5 cm (as H-PG's)."""


def e2cnn():
    """The e2cnn modules ``(gspaces, nn)``, imported on first use, its import-time warnings about torch's
    deprecated dtypes silenced."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from e2cnn import gspaces
            from e2cnn import nn as enn
    except ImportError:
        from hybridgrasp.errors import UserError

        raise UserError("the equivariant learner needs e2cnn: pip install 'e2cnn>=0.2.3'") from None
    return gspaces, enn


def gspace(gspaces, group: int):
    """Rotations by multiples of 360/N degrees acting on the image plane; N = 1: no symmetry (plain convolutions)."""
    return gspaces.TrivialOnR2() if group == 1 else gspaces.Rot2dOnR2(group)


def _block(enn, cin, cout) -> list:
    return [enn.R2Conv(cin, cout, 3, padding=1), enn.ReLU(cout, inplace=True)]


class PixelNet(nn.Module):
    """q1: (N, 1, H, W) scaled depth -> (N, 1, H/2, W/2) predicted grasp success per pixel (logits).

    Four scales of regular fields ``widths`` (halving the image each), a decoder with skip connections back to
    the first scale, then group pooling and a 1x1 convolution."""

    def __init__(self, group: int = 8, widths: tuple[int, ...] = (4, 8, 16, 16), harmonics: bool = False) -> None:
        super().__init__()
        gspaces, enn = e2cnn()
        self.gspace = gspace(gspaces, group)
        self.group = group
        g = self.gspace
        self.input_type = enn.FieldType(g, [g.trivial_repr])
        types = [enn.FieldType(g, w * [g.regular_repr]) for w in widths]
        self.stem = enn.SequentialModule(*_block(enn, self.input_type, types[0]), *_block(enn, types[0], types[0]))
        self.down = nn.ModuleList(
            enn.SequentialModule(enn.PointwiseMaxPool(a, 2), *_block(enn, a, b)) for a, b in itertools.pairwise(types))
        self.up = nn.ModuleList(enn.SequentialModule(*_block(enn, a + b, b))
                                for a, b in zip(types[1:][::-1], types[:-1][::-1], strict=True))
        self.upsample = nn.ModuleList(enn.R2Upsampling(t, 2) for t in types[1:][::-1])
        self.pool = enn.GroupPooling(types[0])
        self.head = nn.Conv2d(widths[0], 1, 1)
        self.harmonics = nn.Parameter(harmonic_weights(group, widths[0])) if harmonics else None
        """Joint map only: each pixel's harmonics of Q(phi) from its regular fields (``harmonic_coefficients``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 1, H/2, W/2) values, or with ``harmonics`` (N, 1 + 2 * HARMONICS, H/2, W/2) coefficients of each
        pixel's Q(phi) (the constant from the invariant head)."""
        _, enn = e2cnn()
        x = nn.functional.avg_pool2d(x * INPUT_SCALE, 2)
        skips = [self.stem(enn.GeometricTensor(x, self.input_type))]
        for down in self.down:
            skips.append(down(skips[-1]))
        y = skips.pop()
        for up, upsample in zip(self.up, self.upsample, strict=True):
            y = up(enn.tensor_directsum([upsample(y), skips.pop()]))
        constant = self.head(self.pool(y).tensor)
        if self.harmonics is None:
            return constant
        turning = harmonic_coefficients(y.tensor.permute(0, 2, 3, 1), self.harmonics, self.group)
        return torch.cat([constant, turning.permute(0, 3, 1, 2)], dim=1)


class AngleNet(nn.Module):
    """q2: (N, 1, S, S) crops of scaled depth centred on the grasp pixel -> (N, 1 + 2 * HARMONICS) Fourier
    coefficients of Q(phi) (``fourier_q``).

    Regular fields over three halvings of the crop, averaged over the remaining grid (rotations of the crop
    permute it), then harmonic m from each field's Fourier component of frequency 2m (mod N) and the constant
    from group pooling."""

    def __init__(self, group: int = 8, widths: tuple[int, ...] = (4, 8, 16)) -> None:
        super().__init__()
        gspaces, enn = e2cnn()
        g = self.gspace = gspace(gspaces, group)
        self.input_type = enn.FieldType(g, [g.trivial_repr])
        types = [enn.FieldType(g, w * [g.regular_repr]) for w in widths]
        layers = _block(enn, self.input_type, types[0])
        for a, b in itertools.pairwise(types):
            layers += [enn.PointwiseMaxPool(a, 2), *_block(enn, a, b)]
        layers += [enn.PointwiseMaxPool(types[-1], 2)]
        self.features = enn.SequentialModule(*layers)
        self.group = group
        self.harmonics = nn.Parameter(harmonic_weights(group, widths[-1]))
        """One complex weight, as (real, imaginary), per harmonic and field (no bias: a constant would not turn)."""
        self.pool = enn.GroupPooling(types[-1])
        self.constant = nn.Linear(widths[-1], 1)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        _, enn = e2cnn()
        features = self.features(enn.GeometricTensor(crops * INPUT_SCALE, self.input_type))
        features = enn.GeometricTensor(features.tensor.mean(dim=(-1, -2), keepdim=True), features.type)
        constant = self.constant(self.pool(features).tensor[:, :, 0, 0])
        return torch.cat([constant, self._harmonics(features.tensor[:, :, 0, 0])], dim=1)

    def _harmonics(self, pooled: torch.Tensor) -> torch.Tensor:
        return harmonic_coefficients(pooled, self.harmonics, self.group)


def harmonic_weights(group: int, fields: int) -> torch.Tensor:
    """Initial complex weights (HARMONICS, fields, 2) of ``harmonic_coefficients``."""
    return torch.randn(HARMONICS, fields, 2) / math.sqrt(group * fields)


def harmonic_coefficients(regular: torch.Tensor, weights: torch.Tensor, group: int) -> torch.Tensor:
    """(..., F * G) values of F regular C_G fields -> (..., 2 * HARMONICS): (a_m, b_m) for m = 1..HARMONICS.

    A turn by one group step shifts each regular field's G values cyclically, which multiplies their discrete
    Fourier component of frequency f by a phase; the component of frequency 2m (mod G) turns as harmonic m of
    Q(phi) must, so complex-linear maps of those components (``weights``: one complex weight per field and
    harmonic) keep the head equivariant. For G = 1 (no symmetry) the components are the fields themselves and
    the map is any linear one."""
    lead, fields = regular.shape[:-1], regular.shape[-1] // group
    spectrum = torch.fft.fft(regular.reshape(*lead, fields, group), dim=-1)
    z = spectrum[..., [(2 * m) % group for m in range(1, HARMONICS + 1)]]  # (..., F, M)
    c = torch.einsum("...fm,mf->...m", z, torch.view_as_complex(weights.contiguous()))
    return torch.stack([c.real, c.imag], dim=-1).reshape(*lead, 2 * HARMONICS)


def fourier_basis(angles: torch.Tensor) -> torch.Tensor:
    """(..., 1 + 2 * HARMONICS): 1, cos 2 phi, sin 2 phi, cos 4 phi, ... at each angle."""
    terms = [torch.ones_like(angles)]
    for m in range(1, HARMONICS + 1):
        terms += [torch.cos(2 * m * angles), torch.sin(2 * m * angles)]
    return torch.stack(terms, dim=-1)


def fourier_q(coefficients: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Q(phi) of (N, 1 + 2 * HARMONICS) coefficients, each at its own angle of (N,) angles: (N,)."""
    if angles.shape != coefficients.shape[:1]:
        raise ValueError(f"one angle per row of coefficients: got {tuple(angles.shape)} angles for "
                         f"{coefficients.shape[0]} rows (fourier_grid reads every row on one grid)")
    return (fourier_basis(angles) * coefficients).sum(-1)


def fourier_grid(coefficients: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Q(phi) of (N, 1 + 2 * HARMONICS) coefficients on a shared (K,) grid of angles: (N, K)."""
    return coefficients @ fourier_basis(grid).T


ANGLE_GRID = torch.linspace(-math.pi / 2, math.pi / 2, 361)[:-1]
"""Half-degree grid of jaw angles on which the best angle is found, then refined (``best_angle``)."""


def best_angle(coefficients: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The angle in [-pi/2, pi/2) that maximises Q(phi), and Q there: the grid's best, then one Newton step on
    the analytic derivatives (kept only where it stays within the grid cell and does not lower Q)."""
    q = fourier_grid(coefficients, ANGLE_GRID)
    value, at = q.max(dim=1)
    phi = ANGLE_GRID[at]
    m = torch.arange(1, HARMONICS + 1, dtype=coefficients.dtype)
    a, b = coefficients[:, 1::2], coefficients[:, 2::2]
    w = 2 * m * phi[:, None]
    d1 = (2 * m * (-a * torch.sin(w) + b * torch.cos(w))).sum(1)
    d2 = (-(2 * m) ** 2 * (a * torch.cos(w) + b * torch.sin(w))).sum(1)
    step = torch.where(d2 < 0, -d1 / d2.clamp(max=-1e-9), torch.zeros_like(d1))
    half = math.pi / 720
    refined = phi + step.clamp(-half, half)
    refined_q = fourier_q(coefficients, refined)
    better = refined_q >= value
    phi = torch.where(better, refined, phi)
    value = torch.where(better, refined_q, value)
    return torch.remainder(phi + math.pi / 2, math.pi) - math.pi / 2, value


def export(module: nn.Module) -> nn.Module:
    """A copy of ``module`` for evaluation whose e2cnn layers are plain torch modules (the same outputs, several
    times faster: no filter expansion per call)."""
    _, enn = e2cnn()
    module.eval()
    for name, child in list(module.named_children()):
        if isinstance(child, enn.EquivariantModule):
            setattr(module, name, _Plain(child))
        elif isinstance(child, nn.ModuleList):
            setattr(module, name, nn.ModuleList(_Plain(c) if isinstance(c, enn.EquivariantModule) else c
                                                for c in child))
    return module


class _Plain(nn.Module):
    """An exported e2cnn layer that still takes and gives ``GeometricTensor``s, so the net's forward is unchanged."""

    def __init__(self, module) -> None:
        super().__init__()
        self.module, self.out_type = module.export(), module.out_type

    def forward(self, x):
        _, enn = e2cnn()
        return enn.GeometricTensor(self.module(x.tensor), self.out_type)
