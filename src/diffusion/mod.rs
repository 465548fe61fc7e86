//! (under construction: see issue 3)
