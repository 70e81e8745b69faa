//! The words of text files (pose lines, time lists, headers): numbers parsed with a
//! sentence for what is not one, and words quoted short enough for a message.

/// Parses one number of a text file (a pose entry, a time): a finite `f64`, else a
/// sentence quoting the word (cut to 40 characters, so a huge word does not make a huge
/// message).
pub fn finite_number(word: &str) -> Result<f64, String> {
    match word.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("'{}' is not a finite number", quote(word))),
        Err(_) => Err(format!("'{}' is not a number", quote(word))),
    }
}

/// Parses one number of a table whose rows may hold NaN or infinities (NCLT's ground
/// truth has NaN rows, which its reader skips): any `f64`, else a sentence quoting the
/// word as [`finite_number`] does.
pub fn number(word: &str) -> Result<f64, String> {
    word.parse::<f64>()
        .map_err(|_| format!("'{}' is not a number", quote(word)))
}

/// `word`, cut to 40 characters with an ellipsis, for a message.
pub fn quote(word: &str) -> String {
    let mut out: String = word.chars().take(40).collect();
    if out.len() < word.len() {
        out.push('…');
    }
    out
}
