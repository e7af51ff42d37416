
document.addEventListener('load',function(e){var t=e.target;if(t.tagName==='IMG')t.classList.add('loaded')},true);
document.addEventListener('error',function(e){var t=e.target;if(t.tagName==='IMG'){t.classList.add('missing');
t.title='missing file: '+t.getAttribute('src')}},true);
document.addEventListener('click',function(e){var t=e.target,lb=document.getElementById('lightbox');if(!lb)return;
if(t.tagName==='IMG'&&t.closest('figure')){lb.querySelector('img').src=t.currentSrc||t.src;
lb.querySelector('div').textContent=t.alt;lb.classList.add('open');e.preventDefault()}
else if(t.closest('#lightbox')){lb.classList.remove('open')}});
document.addEventListener('keydown',function(e){if(e.key==='Escape'){var lb=document.getElementById('lightbox');
if(lb)lb.classList.remove('open')}});
