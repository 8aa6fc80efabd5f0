//! The progress bars of `kilc-tune`: indicatif on a terminal, nothing elsewhere.
use indicatif::{ProgressBar, ProgressStyle};
use kilc::workflow::say::Bar;
use std::io::IsTerminal;

/// An indicatif bar on stderr, hidden where stderr is not a terminal.
struct Terminal(ProgressBar);

impl Bar for Terminal {
    fn drawn(&self) -> bool {
        !self.0.is_hidden()
    }
    fn set(&self, done: u64, total: u64, message: &str) {
        self.0.set_length(total);
        self.0.set_position(done);
        self.0.set_message(message.to_string());
    }
    fn println(&self, text: &str) {
        if self.0.is_hidden() {
            eprintln!("{text}");
        } else {
            self.0.println(text);
        }
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

/// The bar of one piece of work ([`kilc::workflow::say::BarMaker`]).
pub fn terminal() -> Box<dyn Bar> {
    if !std::io::stderr().is_terminal() {
        return Box::new(Terminal(ProgressBar::hidden()));
    }
    let bar = ProgressBar::new(1);
    if let Ok(style) = ProgressStyle::with_template("{msg:28} [{bar:40}] {pos}/{len} ({elapsed})") {
        bar.set_style(style);
    }
    Box::new(Terminal(bar))
}
