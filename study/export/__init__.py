"""C export of a controller step: the generated C, its check and cost (:mod:`.codegen`), the
export folder as a spec to a result (:mod:`.run`) and the C test program's template
(``test_program.c``)."""
