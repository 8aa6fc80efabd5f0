//! PNG figures of a KILC run, as pure functions of plain data (feature
//! `plots`; [`index_md`], a text page, is always built).
//!
//! Every figure comes in two forms:
//!
//! * `name(path, size, ...) -> Result<()>` renders and writes one PNG file
//!   (under a temporary sibling name, renamed into place when complete);
//! * `name_png(size, ...) -> Result<Vec<u8>>` renders the same figure into
//!   encoded PNG bytes, for an [`crate::io::OutputSet`] or for tests.
//!
//! `size` is `(width, height)` in pixels; [`DEFAULT_SIZE`] is 1200 x 800.
//! Inputs are validated first: NaN or infinite values that must be plotted,
//! empty series and mismatched lengths are [`crate::error::KilcError::Input`]
//! errors that name the figure and the series. Rendering never changes a number; units are
//! converted for display only (metres are shown in mm).
//!
//! Text is drawn with the DejaVu fonts embedded in the binary (registered with
//! plotters' `ab_glyph` backend at first use), so no system fonts or
//! fontconfig are needed. Images are rendered into an RGB buffer by plotters'
//! bitmap backend and encoded with the `png` crate.
//!
//! Figures: [`time_domain`], [`convergence`], [`impulse_response`],
//! [`evidence_landscape`], [`family_ranking`], [`prediction_check`],
//! [`spectra`], [`robust`], [`export_check_png`]; the page [`index_md`]; the spectrum [`amplitude_spectrum`].

#[cfg(feature = "plots")]
mod common;
#[cfg(feature = "plots")]
mod convergence;
#[cfg(feature = "plots")]
mod export;
#[cfg(feature = "plots")]
mod impulse;
mod index;
#[cfg(feature = "plots")]
mod landscape;
#[cfg(feature = "plots")]
mod ranking;
#[cfg(feature = "plots")]
mod robust;
#[cfg(feature = "plots")]
mod spectrum;
#[cfg(feature = "plots")]
mod structure_map;
#[cfg(feature = "plots")]
mod time;

#[cfg(feature = "plots")]
pub use common::{fonts_ready, PALETTE, SANS};
#[cfg(feature = "plots")]
pub use convergence::{convergence, convergence_png};
#[cfg(feature = "plots")]
pub use export::export_check_png;
#[cfg(feature = "plots")]
pub use impulse::{impulse_response, impulse_response_png};
pub use index::index_md;
#[cfg(feature = "plots")]
pub use landscape::{evidence_landscape, evidence_landscape_png, Landscape};
#[cfg(feature = "plots")]
pub use ranking::{family_ranking, family_ranking_png};
#[cfg(feature = "plots")]
pub use robust::{robust, robust_png, RobustSeries};
#[cfg(feature = "plots")]
pub use spectrum::{amplitude_spectrum, spectra, spectra_png};
#[cfg(feature = "plots")]
pub use structure_map::{structure_map, structure_map_png, MapPoint};
#[cfg(feature = "plots")]
pub use time::{prediction_check, prediction_check_png, time_domain, time_domain_png, Series};

/// Default figure size in pixels, `(width, height)`.
pub const DEFAULT_SIZE: (u32, u32) = (1200, 800);

/// Smallest accepted figure size in pixels, `(width, height)`.
pub const MIN_SIZE: (u32, u32) = (400, 300);

/// Largest accepted figure width or height in pixels.
pub const MAX_SIDE: u32 = 8000;

#[cfg(feature = "plots")]
/// Write encoded PNG bytes to `path` atomically (temporary sibling, then rename).
pub fn write_png(path: &std::path::Path, bytes: &[u8]) -> crate::error::Result<()> {
    let mut set = crate::io::OutputSet::new();
    set.write(path, bytes)?;
    set.commit()
}
