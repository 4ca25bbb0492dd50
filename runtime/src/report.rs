//! Errors as one line, for a process's last words and its log.
//!
//! The libraries' errors read "Unable to X since Y", where Y is the
//! source's own message, and they also expose that source through
//! [`Error::source`] so that callers can match on it. Printing the chain
//! the usual way (anyhow's `{:#}`) then says Y twice; [`one_line`] joins
//! the chain with ": " and leaves out a cause whose text is already there.

use std::error::Error;

/// `error` and its causes on one line, each cause's text at most once.
pub fn one_line(error: &(dyn Error + 'static)) -> String {
    let mut line = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        cause = c.source();
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error with a message and an optional source.
    #[derive(Debug)]
    struct Layer(String, Option<Box<Layer>>);

    impl std::fmt::Display for Layer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(&self.0)
        }
    }

    impl Error for Layer {
        fn source(&self) -> Option<&(dyn Error + 'static)> {
            self.1.as_deref().map(|l| l as &(dyn Error + 'static))
        }
    }

    fn layer(message: &str, source: Option<Layer>) -> Layer {
        Layer(message.into(), source.map(Box::new))
    }

    #[test]
    fn a_cause_the_message_quotes_is_not_repeated() {
        let io = layer("No such file or directory (os error 2)", None);
        let e = layer(
            "Unable to read the checkpoint /x since No such file or directory (os error 2)",
            Some(io),
        );
        assert_eq!(
            one_line(&e),
            "Unable to read the checkpoint /x since No such file or directory (os error 2)"
        );
    }

    #[test]
    fn causes_the_message_does_not_quote_are_joined_in_order() {
        let io = layer("permission denied", None);
        let save = layer("Unable to write /w since permission denied", Some(io));
        let context = layer("Unable to export", Some(save));
        assert_eq!(
            one_line(&context),
            "Unable to export: Unable to write /w since permission denied"
        );
        let inner = layer("disk full", None);
        let middle = layer("write failed", Some(inner));
        let outer = layer("Unable to save", Some(middle));
        assert_eq!(one_line(&outer), "Unable to save: write failed: disk full");
    }

    #[test]
    fn an_anyhow_chain_reads_the_same() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let e = anyhow::Error::new(io).context("Unable to open the log since gone");
        assert_eq!(one_line(&*e), "Unable to open the log since gone");
    }
}
