//! Output activations of the radiance field, applied on the host after the MLP, with
//! their derivatives (the backward pass of compositing flows through them).
//!
//! - density: NeRF `relu(raw)`; Mip-NeRF `softplus(raw + bias)`, bias −1;
//! - colour: `sigmoid(raw)·(1 + 2p) − p` (p = 0 for NeRF, 0.001 for Mip-NeRF).

use crate::config::DensityActivation;

/// `stable_sigmoid`: 1/(1+e^{−x}) without overflow for |x| large (100 → 1 exactly,
/// −100 → 3.7e−44, never NaN; NaN input → 0.5).
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    if x.is_nan() {
        0.5
    } else if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// `stable_softplus`: ln(1 + e^x) = max(x, 0) + ln(1 + e^{−|x|}); finite for any finite x
/// (softplus(100) = 100, softplus(−100) ≈ 3.7e−44), NaN input → 0.
#[inline]
pub fn softplus(x: f32) -> f32 {
    if x.is_nan() {
        0.0
    } else {
        x.max(0.0) + (-x.abs()).exp().ln_1p()
    }
}

/// `softplus(x)` and its derivative `sigmoid(x)`, the same bits as those two, from one
/// exponential: both take e^{−|x|} (sigmoid's e^{−x} for x ≥ 0, e^{x} below).
#[inline]
pub fn softplus_and_sigmoid(x: f32) -> (f32, f32) {
    if x.is_nan() {
        return (0.0, 0.5);
    }
    let e = (-x.abs()).exp();
    let s = if x >= 0.0 {
        1.0 / (1.0 + e)
    } else {
        e / (1.0 + e)
    };
    (x.max(0.0) + e.ln_1p(), s)
}

/// Density and dσ/dx at `x` (the raw network output plus the method's density bias).
#[inline]
pub fn density(x: f32, activation: DensityActivation) -> (f32, f32) {
    match activation {
        DensityActivation::Relu => {
            if x > 0.0 {
                (x, 1.0)
            } else {
                (0.0, 0.0)
            }
        }
        DensityActivation::Softplus => softplus_and_sigmoid(x),
    }
}

/// Colour channel and dc/draw for one raw network output.
#[inline]
pub fn colour(raw: f32, padding: f32) -> (f32, f32) {
    let s = sigmoid(raw);
    let scale = 1.0 + 2.0 * padding;
    (s * scale - padding, s * (1.0 - s) * scale)
}
