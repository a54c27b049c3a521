/*
 * pil_hook.c: the cost accounting of the PIL (host_sim.pil) as a unicorn block hook.
 *
 * A Python block hook costs about 0.5 us per translation block (a ctypes call) and the
 * controller executes about 550 blocks per step. The same accounting compiled with the
 * host compiler (cffi, like the SIL) and registered with uc_hook_add directly costs a few
 * nanoseconds per block. Per code halfword it reads prefix sums of the instruction count,
 * the static cycle count and the divisions, the cycle correction of a block's first
 * instruction (a load is never pipelined there), the start of the instruction that ends
 * at that halfword and its branch kind; it keeps the running counts, a pending branch
 * (taken when the next block does not start at its fall-through), a difference array of
 * executed instructions (profile), taken-branch counts per branch, and the distinct
 * 128-bit flash lines fetched (code) and read (data) in the current invocation. A model
 * of the ART accelerator's caches (I-cache 64 lines, D-cache 8 lines of 128 bits, fully
 * associative, LRU, kept across invocations) counts their misses.
 *
 * Host code (x86-64 or any host unicorn runs on), not firmware: built by
 * host_sim/pil/hook.py with -O2 -std=c99.
 */
#include <stddef.h>
#include <stdint.h>

#include "pil_hook.h"

typedef int (*uc_hook_add_t)(void *uc, size_t *hh, int type, void *callback, void *user_data,
                             uint64_t begin, uint64_t end, ...);

static void mark(uint32_t *marks, uint32_t epoch, uint64_t *count, uint64_t first, uint64_t last,
                 uint32_t nlines)
{
    for (uint64_t l = first; l <= last && l < nlines; l++) {
        if (marks[l] != epoch) {
            marks[l] = epoch;
            (*count)++;
        }
    }
}

/* 1 on a hit; on a miss the least recently used line is replaced (tags are line + 1) */
static int lru(uint32_t *tag, uint64_t *age, int ways, uint32_t line, uint64_t *tick)
{
    int victim = 0;
    for (int i = 0; i < ways; i++) {
        if (tag[i] == line + 1u) {
            age[i] = ++*tick;
            return 1;
        }
        if (age[i] < age[victim]) {
            victim = i;
        }
    }
    tag[victim] = line + 1u;
    age[victim] = ++*tick;
    return 0;
}

/* the I-cache: 64 lines, fully associative, LRU (a list over 64 nodes and a line index) */
static void to_front(pil_acct_t *a, int32_t k)
{
    if (k == a->ihead) {
        return;
    }
    int32_t p = a->inode_prev[k], n = a->inode_next[k];
    a->inode_next[p] = n;              /* k is not the head: p exists */
    if (n >= 0) {
        a->inode_prev[n] = p;
    } else {
        a->itail = p;
    }
    a->inode_prev[k] = -1;
    a->inode_next[k] = a->ihead;
    a->inode_prev[a->ihead] = k;
    a->ihead = k;
}

static int icache(pil_acct_t *a, uint32_t line)
{
    int32_t k = a->where[line];
    if (k >= 0) {
        to_front(a, k);
        return 1;
    }
    k = a->itail;                      /* evict the least recently used line */
    if (a->inode_line[k] != UINT32_MAX) {
        a->where[a->inode_line[k]] = -1;
    }
    a->inode_line[k] = line;
    a->where[line] = k;
    to_front(a, k);
    return 0;
}

static void fetch(pil_acct_t *a, uint64_t first, uint64_t last)
{
    for (uint64_t l = first; l <= last; l++) {
        if ((int64_t)l == a->last_line) {
            continue;                  /* the most recent line: a hit, already the newest */
        }
        if (l >= a->nlines) {
            break;
        }
        if (!icache(a, (uint32_t)l)) {
            a->imiss++;
            if ((int64_t)l != a->last_line + 1) {
                a->imiss_jump++;       /* not the line after the previous one: no prefetch */
            }
        }
        a->last_line = (int64_t)l;
    }
}

static void block_cb(void *uc, uint64_t address, uint32_t size, void *ud)
{
    (void)uc;
    pil_acct_t *a = (pil_acct_t *)ud;
    uint64_t off = address - a->base;
    uint64_t s = off >> 1, e = (off + size) >> 1;
    if (address < a->base || e > a->nhalf || a->last_start[e] < 0) {
        a->bad++;
        a->bad_addr = address;
        a->pend_kind = 0;
        return;
    }
    if (a->pend_kind == 1 || (a->pend_kind == 2 && s != a->pend_ft)) {
        a->taken++;
        a->taken_hits[a->pend_idx]++;
    }
    a->n += a->cum_n[e] - a->cum_n[s];
    a->cyc += (uint64_t)((int64_t)(a->cum_c[e] - a->cum_c[s]) + a->corr[s]);
    a->ndiv += a->cum_div[e] - a->cum_div[s];
    uint32_t l = (uint32_t)a->last_start[e];
    a->pend_kind = a->kind[l];
    a->pend_ft = (uint32_t)e;
    a->pend_idx = l;
    a->diff[s]++;
    a->diff[e]--;
    a->nblocks++;
    mark(a->imark, a->epoch, &a->ilines, (address - a->flash_base) >> 4,
         (address + size - 1 - a->flash_base) >> 4, a->nlines);
    fetch(a, (address - a->flash_base) >> 4, (address + size - 1 - a->flash_base) >> 4);
}

static void read_cb(void *uc, int type, uint64_t address, int size, int64_t value, void *ud)
{
    (void)uc; (void)type; (void)value;
    pil_acct_t *a = (pil_acct_t *)ud;
    a->dreads++;
    mark(a->dmark, a->epoch, &a->dlines, (address - a->flash_base) >> 4,
         (address + (uint64_t)size - 1 - a->flash_base) >> 4, a->nlines);
    for (uint64_t l = (address - a->flash_base) >> 4; l <= (address + (uint64_t)size - 1 - a->flash_base) >> 4; l++) {
        if (!lru(a->dtag, a->dage, 8, (uint32_t)l, &a->tick)) {
            a->dmiss++;
        }
    }
}

int pil_install(uintptr_t hook_add, uintptr_t uc, pil_acct_t *a, int type_block, int type_read,
                uint64_t begin, uint64_t end, int with_reads)
{
    uc_hook_add_t add = (uc_hook_add_t)hook_add;
    size_t hh = 0;
    int err = add((void *)uc, &hh, type_block, (void *)block_cb, a, begin, end);
    if (err == 0 && with_reads) {
        err = add((void *)uc, &hh, type_read, (void *)read_cb, a, begin, end);
    }
    return err;
}

void pil_begin(pil_acct_t *a)
{
    a->n = a->cyc = a->taken = a->ndiv = a->nblocks = a->ilines = a->dlines = a->dreads = 0;
    a->imiss = a->imiss_jump = a->dmiss = 0;
    a->pend_kind = 0;
    a->epoch++;
}

void pil_end(pil_acct_t *a)
{
    if (a->pend_kind != 0) {           /* the return to the trampoline: always taken */
        a->taken++;
        a->taken_hits[a->pend_idx]++;
        a->pend_kind = 0;
    }
}
