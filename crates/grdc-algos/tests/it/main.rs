//! Integration tests of grdc-algos: policies stepping real environments.

mod act_alloc;
