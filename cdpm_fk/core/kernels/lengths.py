from numba import njit


@njit(cache=True, error_model='numpy')
def solve_lengths_row(anchors, attachments, L, ml, sl, guess, has_guess, exact_three, pose):
    return False
