/*
 * pil_hook.h: the PIL's compiled block hook (host code, built with cffi; see pil_hook.c).
 *
 * Also the cffi declaration of the module (host_sim/pil/hook.py reads this file and
 * drops its preprocessor lines): keep to declarations cffi can parse.
 */
#ifndef PIL_HOOK_H
#define PIL_HOOK_H

#include <stdint.h>

/* Accounting state: the running counts of one invocation, the tables over the code
 * (per halfword from the code's start: prefix sums of instructions, static cycles and
 * divisions, the first-instruction correction, the start and branch kind of the
 * instruction ending there), the profile arrays and the flash-line marks. */
typedef struct {
    uint64_t n, cyc, taken, ndiv, nblocks, ilines, dlines, dreads, bad, bad_addr;
    uint32_t epoch;
    int32_t pend_kind;
    uint32_t pend_ft, pend_idx;
    uint64_t base;
    uint32_t nhalf;
    const uint32_t *cum_n, *cum_c, *cum_div;
    const int32_t *corr, *last_start;
    const uint8_t *kind;
    int64_t *diff;
    uint64_t *taken_hits;
    uint32_t *imark, *dmark;
    uint64_t flash_base;
    uint32_t nlines;
    /* ART accelerator model: I-cache 64 x 128-bit lines, D-cache 8 lines, LRU, persistent */
    int32_t *where;            /* flash line -> I-cache node, or -1 */
    uint32_t inode_line[64];
    int32_t inode_prev[64], inode_next[64];
    int32_t ihead, itail;
    uint32_t dtag[8];
    uint64_t dage[8];
    uint64_t tick;
    int64_t last_line;
    uint64_t imiss, imiss_jump, dmiss;
} pil_acct_t;

/* Register the block hook (and, with_reads, the flash read hook) with unicorn's
 * uc_hook_add at address hook_add on the engine uc; 0 or unicorn's error code. */
int pil_install(uintptr_t hook_add, uintptr_t uc, pil_acct_t *a, int type_block, int type_read,
                uint64_t begin, uint64_t end, int with_reads);
/* Start an invocation: counts to zero, a new epoch for the line marks. */
void pil_begin(pil_acct_t *a);
/* End an invocation: the pending branch (the return to the trampoline) is taken. */
void pil_end(pil_acct_t *a);

#endif /* PIL_HOOK_H */
