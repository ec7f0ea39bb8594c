//! Instruction tokenisation: the checkpoint's Hugging Face `tokenizer.json` when it has one,
//! else a byte-level fallback (for the tiny preset and untrained checkpoints).

/// BART's `<s>`, `</s>` ids (also used by the byte-level fallback).
const BOS: u32 = 0;
const EOS: u32 = 2;
/// First id given to a byte by the fallback.
const BYTE_OFFSET: u32 = 3;

/// How the instruction becomes token ids.
#[derive(Clone, Debug)]
pub enum TextTokenizer {
    /// A Hugging Face tokenizer (Florence-2 ships BART's byte-level BPE).
    HuggingFace(Box<tokenizers::Tokenizer>),
    /// `<s>`, one id `3 + byte` per UTF-8 byte (folded into the vocabulary when it has fewer
    /// than 259 ids), `</s>`. Only meaningful with weights trained on it.
    ByteLevel {
        /// Vocabulary size of the text embedding.
        vocab_size: usize,
    },
}

impl TextTokenizer {
    /// The byte-level fallback for a vocabulary of `vocab_size` ids (at least 4).
    pub fn byte_level(vocab_size: usize) -> Self {
        TextTokenizer::ByteLevel { vocab_size }
    }

    /// Whether this is the byte-level fallback.
    pub fn is_fallback(&self) -> bool {
        matches!(self, TextTokenizer::ByteLevel { .. })
    }

    /// A short description for command output.
    pub fn describe(&self) -> &'static str {
        match self {
            TextTokenizer::HuggingFace(_) => "Hugging Face tokenizer.json",
            TextTokenizer::ByteLevel { .. } => {
                "byte-level fallback (checkpoint has no tokenizer.json)"
            }
        }
    }

    /// Token ids of `text`, at most `max_len` (≥ 2) of them; truncation keeps the final
    /// end-of-sequence id.
    pub fn encode(&self, text: &str, max_len: usize) -> Result<Vec<u32>, String> {
        if max_len < 2 {
            return Err(format!("no room for instruction tokens (limit {max_len})"));
        }
        let mut ids = match self {
            TextTokenizer::HuggingFace(tok) => tok
                .encode(text, true)
                .map_err(|e| format!("cannot tokenise the instruction: {e}"))?
                .get_ids()
                .to_vec(),
            TextTokenizer::ByteLevel { vocab_size } => {
                if *vocab_size < 4 {
                    return Err(format!("vocabulary of {vocab_size} ids is too small"));
                }
                let span = (*vocab_size as u32 - BYTE_OFFSET).min(256);
                let mut ids = vec![BOS];
                ids.extend(text.bytes().map(|b| BYTE_OFFSET + b as u32 % span));
                ids.push(EOS);
                ids
            }
        };
        if ids.is_empty() {
            ids = vec![BOS, EOS];
        }
        if ids.len() > max_len {
            let last = *ids.last().expect("non-empty");
            ids.truncate(max_len - 1);
            ids.push(last);
        }
        Ok(ids)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_level_fallback_fits_the_vocabulary_and_truncates() {
        let t = TextTokenizer::byte_level(320);
        assert_eq!(t.encode("ab", 10).unwrap(), vec![0, 3 + 97, 3 + 98, 2]);
        assert_eq!(t.encode("abcdef", 4).unwrap(), vec![0, 100, 101, 2]);
        let small = TextTokenizer::byte_level(64);
        assert!(small.encode("ÿÿ ~", 20).unwrap().iter().all(|&i| i < 64));
        assert!(t.encode("x", 1).is_err());
    }
}
