// MathJax for the paper's notation: $...$ in the notebooks, \(...\) from arithmatex.
window.MathJax = {
  tex: {
    inlineMath: [["$", "$"], ["\\(", "\\)"]],
    displayMath: [["$$", "$$"], ["\\[", "\\]"]],
    processEscapes: true,
  },
  options: { skipHtmlTags: ["script", "noscript", "style", "textarea", "pre", "code"] },
};
document$.subscribe(() => { MathJax.typesetPromise && MathJax.typesetPromise(); });
