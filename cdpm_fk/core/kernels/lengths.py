from numba import njit


@njit(cache=True)
def solve_lengths_row(anchors, attachments, L, ml, sl, guess, has_guess, exact_three, pose):
    return False
