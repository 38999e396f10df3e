//! The font of the plots' and figures' text: plotters' pure-Rust text path needs the bytes
//! of a TrueType font, read here from the system's DejaVu Sans. Without one, plots and
//! figures are drawn without text (nothing fails).

use plotters::style::FontStyle;

/// Registers a system sans-serif font for the plot labels (plotters' pure-Rust text
/// path needs the font bytes). Without one, plots are drawn without text.
pub fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        for p in [
            "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
            "/usr/share/fonts/TTF/DejaVuSans.ttf",
            "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        ] {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}
